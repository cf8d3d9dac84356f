"""Scenarios for `ts-pdc-state-feedback`: the closed loop u = sum_j h_j(x) F_j x simulated on the
plant the catalog's scenario names, or on the T-S model's blended form (exact on the model's
region) when it names none.

The scenario (`problems.catalog` entry `scenario`; {} for a custom spec: the defaults below) is

    {"plant": "zerar-eq31",                      optional: a plant of problems.zerar.PLANTS
     "initial_states": [[1.0, -1.0], ...],       default: one state [1, -1, -1, ...]
     "horizon_s": 20.0, "convergence_tol": 1e-3,
     "disturbances": [{"shape": "pulse" | "sine" | "chirp", "amplitude": .., "duration_s": ..,
                       "frequency_rad_s": ..}, ...]}   default: a unit pulse of 1 s, a unit sine
                                                       at 1 rad/s for 10 s

Checks (docs/fuzzy-pdc.md, sec. 6):
- a named plant fits the model (states, inputs, outputs); if not, nothing is simulated;
- from each of the scenario's initial states (w = 0) the state converges: |x(T)| <= tol |x(0)|;
- the Lyapunov function V = x'Px of the certificate decreases along every trajectory: the
  largest (dV/dt + 2 alpha V) / V over the visited states, with dV/dt = 2 x'P f(x, u(x)) taken
  from the right-hand side itself (no differencing of the simulation), is <= 0;
- the trajectories stay in the model's `state_bounds` (where the T-S model is exact);
- for a named plant, the T-S model reproduces A(x), B(x), C(x) at the visited states;
- H-infinity: from x(0) = 0, for each disturbance of the scenario and for a burst at the peak
  frequency of the worst frozen vertex loop, the measured ||v||_2 / ||w||_2 <= gamma.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from problems.zerar import NonlinearPlant, named_plant
from synth.artifact import Artifact
from synth.errors import SpecError
from synth.lti import hinf_norm, worst_input_direction
from synth.spec import check_fields, choice, number, vector
from synth.ts_model import TSModel
from synth.ts_pdc import PdcSpec, parse_spec
from verify import Check, Outcome, at_most
from verify import plots as plotting
from verify.metrics import l2_norm, peak_frequency
from verify.sim import SimResult, feedback, simulate

RTOL, ATOL = 1e-9, 1e-12
SAMPLES_PER_S = 100
DIVERGENCE = 1e3        # |x| beyond this times max(1, |x(0)|) counts as diverged (a fast-growing
                        # x1 makes sin^2 x1 oscillate so fast the integrator would crawl)
BURST_PERIODS = 30
BURST_MAX_S = 60.0       # a peak near DC would otherwise ask for hours of simulation
MODEL_EXACT_TOL = 1e-12  # |T-S model - plant| at the visited states (round-off of the blend)
DISTURBANCE_SHAPES = ("pulse", "sine", "chirp")


# --- The scenario -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Disturbance:
    """An exogenous signal w(t) for the measured L2 gain."""
    shape: str                  # pulse: amplitude on [0, duration_s]; sine; chirp (0 -> frequency)
    amplitude: float
    duration_s: float
    frequency_rad_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    """What the closed loop is simulated on and from (module docstring)."""
    plant: NonlinearPlant | None        # None: the T-S model's blended form
    initial_states: np.ndarray          # (k, n)
    horizon_s: float
    convergence_tol: float              # |x(T)| <= tol * |x(0)|
    disturbances: tuple[Disturbance, ...]


DEFAULT_SCENARIO = {"initial_states": None, "horizon_s": 20.0, "convergence_tol": 1e-3,
                    "disturbances": [{"shape": "pulse", "amplitude": 1.0, "duration_s": 1.0},
                                     {"shape": "sine", "amplitude": 1.0, "duration_s": 10.0,
                                      "frequency_rad_s": 1.0}]}


def _parse_disturbance(raw: Any, field: str) -> Disturbance:
    check_fields(raw, field, {"shape", "amplitude", "duration_s"}, {"frequency_rad_s"})
    shape = choice(raw["shape"], f"{field}.shape", DISTURBANCE_SHAPES)
    frequency = number(raw.get("frequency_rad_s", 0.0), f"{field}.frequency_rad_s", low=0.0)
    if shape in ("sine", "chirp") and frequency <= 0.0:
        raise SpecError(f"{field}.frequency_rad_s", f"a {shape} needs a frequency > 0")
    return Disturbance(shape, number(raw["amplitude"], f"{field}.amplitude", low=0.0, low_open=True),
                       number(raw["duration_s"], f"{field}.duration_s", low=0.0, low_open=True), frequency)


def parse_scenario(raw: Any, model: TSModel, field: str = "scenario") -> Scenario:
    """Validate a catalog scenario against the artifact's model (SpecError naming the field).

    Parameters
    ----------
    raw : dict
        The scenario (module docstring); missing fields take DEFAULT_SCENARIO's values.
    model : TSModel
        The model the controller was designed on (the initial states' dimension).
    field : str
        The dotted name errors are reported under.

    Returns
    -------
    Scenario
    """
    check_fields(raw, field, set(), set(DEFAULT_SCENARIO) | {"plant"})
    merged = {**DEFAULT_SCENARIO, **raw}
    plant = named_plant(raw["plant"], f"{field}.plant") if raw.get("plant") is not None else None
    n_states = model.n_states
    if merged["initial_states"] is None:
        merged["initial_states"] = [[1.0] + [-1.0] * (n_states - 1)]
    states = merged["initial_states"]
    if not isinstance(states, list) or not states:
        raise SpecError(f"{field}.initial_states", "expected a non-empty list of states")
    x0 = np.array([vector(s, f"{field}.initial_states[{k}]", length=n_states) for k, s in enumerate(states)])
    if not isinstance(merged["disturbances"], list):
        raise SpecError(f"{field}.disturbances", "expected a list")
    disturbances = tuple(_parse_disturbance(d, f"{field}.disturbances[{k}]")
                         for k, d in enumerate(merged["disturbances"]))
    return Scenario(plant, x0, number(merged["horizon_s"], f"{field}.horizon_s", low=0.0, low_open=True),
                    number(merged["convergence_tol"], f"{field}.convergence_tol", low=0.0, low_open=True),
                    disturbances)


# --- The closed loop ----------------------------------------------------------------------------


class ClosedLoop:
    """xdot = A(x) x + B(x) u + B1(x) w with u = sum_j h_j(x) F_j x; v = C1(x) x + D12(x) u + D11(x) w.

    A(x), B(x) are the named plant's (None: the T-S model's blends); B1, C1, D11, D12 are always
    the model's (the H-infinity channel is part of the design problem, not of the plant).

    `plant(t, x, u, w_of_t)` is the plant f(t, x, u, params) with the disturbance signal as its
    params (None: w = 0); `rhs(t, x, w_of_t)` the closed loop under the PDC law. The blends
    sum_i h_i(x) M_i are taken from stacked rule matrices with h(x) computed once per state (the
    plant and the law ask for it at the same x)."""

    def __init__(self, spec: PdcSpec, gains: list[np.ndarray], plant: NonlinearPlant | None = None):
        self.spec, self.model, self.gains = spec, spec.model, gains
        stacks = {name: np.array([rule.get(name) for rule in self.model.rules])
                  for name in ("A", "B", "B1", "C1", "D11", "D12") if self.model.has(name)}
        stacks["F"] = np.array(gains)
        # (r, rows * cols) and the matrix shape: a blend is one vector-matrix product
        self._stacks = {name: (m.reshape(len(m), -1), m.shape[1:]) for name, m in stacks.items()}
        self._last_x, self._last_h = None, None
        if plant is not None:
            self.plant_matrices = lambda x: (plant.a(x), plant.b(x))
        else:
            self.plant_matrices = lambda x: (self._blend("A", x), self._blend("B", x))
        self.hinf = spec.objective == "hinf"
        self.rhs = feedback(self.plant, lambda t, x, w_of_t: self.control(x))

    def memberships(self, x: np.ndarray) -> np.ndarray:
        if self._last_x is None or not np.array_equal(x, self._last_x):
            self._last_x, self._last_h = np.array(x, dtype=float), self.model.memberships(x)
        return self._last_h

    def _blend(self, name: str, x: np.ndarray) -> np.ndarray:
        flat, shape = self._stacks[name]
        return (self.memberships(x) @ flat).reshape(shape)

    def control(self, x: np.ndarray) -> np.ndarray:
        return self._blend("F", x) @ x

    def plant(self, t: float, x: np.ndarray, u: np.ndarray, w_of_t=None) -> np.ndarray:
        a, b = self.plant_matrices(x)
        dx = a @ x + b @ u
        if w_of_t is not None:
            dx = dx + self._blend("B1", x) @ w_of_t(t)
        return dx

    def output(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        return self._blend("C1", x) @ x + self._blend("D12", x) @ self.control(x) + self._blend("D11", x) @ w


def disturbance_signal(d: Disturbance, n_w: int, direction: np.ndarray | None = None):
    """w(t) as a function: the same signal on every channel scaled by 1/sqrt(n_w), or, for a sine
    with a complex `direction` v (|v| = 1), channel k gets |v_k| sin(w t + arg v_k)."""
    scale = d.amplitude / np.sqrt(n_w)

    def w(t: float) -> np.ndarray:
        if t > d.duration_s:
            return np.zeros(n_w)
        if direction is not None and d.shape == "sine":
            return d.amplitude * np.abs(direction) * np.sin(d.frequency_rad_s * t + np.angle(direction))
        if d.shape == "pulse":
            value = 1.0
        elif d.shape == "sine":
            value = np.sin(d.frequency_rad_s * t)
        else:  # chirp: instantaneous frequency rising linearly from 0 to frequency_rad_s
            value = np.sin(0.5 * d.frequency_rad_s * t * t / d.duration_s)
        return scale * value * np.ones(n_w)
    return w


def run(loop: ClosedLoop, x0: np.ndarray, t_final_s: float, w_of_t=None, breaks=()) -> SimResult:
    """The closed loop on [0, t_final_s], sampled at SAMPLES_PER_S, restarted at `breaks` (the
    disturbance's switching times), stopped if |x| passes DIVERGENCE max(1, |x(0)|)."""
    x0 = np.asarray(x0, dtype=float)
    t_eval = np.linspace(0.0, t_final_s, max(int(t_final_s * SAMPLES_PER_S), 2) + 1)
    return simulate(loop.rhs, x0, t_final_s, params=w_of_t, t_eval=t_eval, breaks=breaks,
                    diverge_at=DIVERGENCE * max(1.0, float(np.linalg.norm(x0))), rtol=RTOL, atol=ATOL)


@dataclasses.dataclass(frozen=True)
class _Burst:
    disturbance: Disturbance
    direction: np.ndarray       # complex input direction (top right singular vector)


def _worst_vertex_burst(spec: PdcSpec, gains: list[np.ndarray]) -> _Burst | None:
    """A sine burst at the peak frequency of the frozen vertex loop (A_i + B_i F_i) with the
    largest H-infinity norm, along that loop's worst input direction: the input that comes
    closest to gamma near that vertex."""
    best = None
    for i, rule in enumerate(spec.model.rules):
        a, b, c, d = rule.A + rule.B @ gains[i], rule.B1, rule.C1 + rule.D12 @ gains[i], rule.D11
        norm = hinf_norm(a, b, c, d)
        if not np.isfinite(norm):
            continue
        if best is None or norm > best[0]:
            omega = peak_frequency(a, b, c, d)
            best = (norm, omega, worst_input_direction(a, b, c, d, omega))
    if best is None:
        return None
    _, omega, direction = best
    return _Burst(Disturbance("sine", 1.0, min(BURST_PERIODS * 2 * np.pi / omega, BURST_MAX_S), omega), direction)


def verify(artifact: Artifact, scenario: dict, plots_dir: Path | None) -> Outcome:
    """Simulate the artifact's closed loop in the catalog's scenario and check its promises.

    Parameters
    ----------
    artifact : Artifact
        A `ts-pdc-state-feedback` artifact (controller `F`, certificate `P`, `gamma` or
        `decay_rate`).
    scenario : dict
        The catalog entry's scenario (module docstring); {} for the defaults.
    plots_dir : Path or None
        Where to write the PNG (None: no plot).

    Returns
    -------
    Outcome
        The checks (module docstring) and the plot.
    """
    spec = parse_spec(artifact.spec)
    scenario = parse_scenario(scenario, spec.model)
    checks: list[Check] = []
    if scenario.plant is not None:
        misfit = scenario.plant.misfit(spec.model)
        checks.append(Check(f"the scenario's plant {scenario.plant.name} fits the model", misfit or "fits",
                            "same states, inputs and outputs", misfit is None))
        if misfit is not None:
            return Outcome(checks)
    gains = [np.atleast_2d(np.array(f, dtype=float)) for f in artifact.controller["F"]]
    lyapunov_p = np.array(artifact.certificate["P"], dtype=float)
    alpha = float(artifact.certificate.get("decay_rate") or 0.0)
    loop = ClosedLoop(spec, gains, scenario.plant)
    runs = []
    for k, x0 in enumerate(scenario.initial_states):
        result = run(loop, x0, scenario.horizon_s)
        t, x = result.t, result.x
        runs.append((x0, t, x))
        # a run stopped by divergence did not reach T: its final ratio is inf
        final = float(np.linalg.norm(x[-1]) / np.linalg.norm(x0)) if result.ok else float("inf")
        checks.append(at_most(f"x(0) = {x0.tolist()}: |x(T)| / |x(0)| at T = {scenario.horizon_s:g} s",
                              final, scenario.convergence_tol))
        v = np.einsum("ti,ij,tj->t", x, lyapunov_p, x)
        dv = np.array([2.0 * xi @ lyapunov_p @ loop.rhs(ti, xi, None) for ti, xi in zip(t, x)])
        # relative rate where V is above round-off; the tail near the origin carries no information
        live = v > 1e-12 * v[0]
        rate = float(np.max((dv[live] + 2.0 * alpha * v[live]) / v[live]))
        checks.append(at_most(f"x(0) = {x0.tolist()}: max (dV/dt + 2 alpha V) / V along the trajectory",
                              rate, 0.0))
        if spec.model.state_bounds is not None:
            lo, hi = spec.model.state_bounds[:, 0], spec.model.state_bounds[:, 1]
            excess = float(np.max(np.maximum(lo - x, x - hi)))
            checks.append(at_most(f"x(0) = {x0.tolist()}: trajectory stays in model.state_bounds", excess, 0.0))
        if scenario.plant is not None:
            checks.append(at_most(f"x(0) = {x0.tolist()}: T-S model = plant {scenario.plant.name} along the "
                                  "trajectory", scenario.plant.model_error(spec.model, x[::10]), MODEL_EXACT_TOL))

    gain_runs = []
    if loop.hinf:
        gamma = float(artifact.certificate["gamma"])
        n_w = spec.model.rules[0].B1.shape[1]
        runs_w = [(d, None) for d in scenario.disturbances]
        burst = _worst_vertex_burst(spec, gains)
        if burst is not None:
            runs_w.append((burst.disturbance, burst.direction))
        for d, direction in runs_w:
            w_of_t = disturbance_signal(d, n_w, direction)
            t_final = d.duration_s + scenario.horizon_s
            result = run(loop, np.zeros(spec.model.n_states), t_final, w_of_t, breaks=(d.duration_s,))
            t, x = result.t, result.x
            w = np.array([w_of_t(ti) for ti in t])
            v = np.array([loop.output(xi, wi) for xi, wi in zip(x, w)])
            ratio = l2_norm(t, v) / l2_norm(t, w) if result.ok else float("inf")
            label = f"{d.shape} {d.amplitude:g} for {d.duration_s:.3g} s" + (
                f" at {d.frequency_rad_s:.4g} rad/s" if d.shape != "pulse" else "")
            checks.append(at_most(f"measured ||v||_2 / ||w||_2 ({label}) <= gamma", ratio, gamma))
            gain_runs.append((label, t, w, v, ratio))

    plots = []
    if plots_dir is not None:
        plots.append(_plot(artifact, loop, runs, gain_runs, Path(plots_dir)))
    return Outcome(checks, plots)


def _plot(artifact: Artifact, loop: ClosedLoop, runs, gain_runs, plots_dir: Path) -> Path:
    """States and control of the initial-state runs; with H-infinity runs, the disturbance
    response: w(t) and |v(t)| from rest, with each run's measured ratio. A T-S model carries no
    physical units (eq. 31 has none): the axes say [-]."""
    rows = 4 if gain_runs else 2
    fig, axes = plotting.figure(rows, size=(8, 2.6 * rows))
    for x0, t, x in runs:
        for s in range(x.shape[1]):
            axes[0].plot(t, x[:, s], label=f"x{s + 1}, x(0) = {x0.tolist()}")
        axes[1].plot(t, [float(np.ravel(loop.control(xi))[0]) for xi in x], label=f"u, x(0) = {x0.tolist()}")
    axes[0].set_ylabel("state x [-]")
    axes[1].set_ylabel("control u [-]")
    for label, t, w, v, ratio in gain_runs:
        axes[2].plot(t, w[:, 0] if w.ndim == 2 else w, label=f"w1, {label}")
        axes[3].plot(t, np.linalg.norm(v, axis=1), label=f"|v|, {label}: ||v||/||w|| = {ratio:.4g}")
    if gain_runs:
        axes[2].set_ylabel("disturbance w [-]")
        axes[3].set_ylabel("|v(t)| from x(0) = 0 [-]")
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{artifact.problem}: PDC state feedback ({artifact.certificate.get('relaxation')})")
    return plotting.save(fig, plots_dir, artifact, "ts-pdc", dpi=110)
