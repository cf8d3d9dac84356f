"""Scenarios of kind ts-hinf-dofc: the fuzzy controller of Zerar's eq. 23 in closed loop with the
plant the catalog's scenario names, or with the exact blended T-S model when it names none.

The scenario (`problems.catalog` entry `scenario`; {} for a custom spec) is

    {"plant": "zerar-eq31",           optional: a plant of problems.zerar.PLANTS (eq. 31 itself)
     "initial_state": [1.0, -1.0]}    optional: default DEFAULT_X0_DOC

What the controller knows (docs/fuzzy.md section 8): its input e = w - y (or y, per
`controller.input`) drives its state; its memberships h(z) are evaluated on the premises read
from the measured output y (eq. 31: the premise state x1 is the output y = C x, C = [1, 0]). A
model whose premise state is not read by a row of C (the same row e_s' times a gain in every
rule) cannot be scheduled by an output-feedback controller: the check "premises are measured"
fails and nothing is simulated. A named plant must fit the model (states, inputs, outputs), or
that check fails and nothing is simulated; along the regulation run the T-S model must equal the
plant (it is exact on its region by the sector construction). Without a named plant the plant is
the blended T-S model x' = A(x) x + B(x) u, y = C(x) x, and the check names say so.

Scenarios:
1. regulation: x(0) from the scenario, controller and weights at rest, w = 0, 40 s:
   |x(40 s)| <= 1e-3 |x(0)|. Settling time (max |x_i| < 2 % of max |x_i(0)|), control effort
   ||u||_2 and max |u| are reported (RegulationMetrics, on the plot), not checked: they have no
   bound to meet;
2. L2 gain: zero initial state, w(t) = 0.5 sin(t) / sqrt(q) on each of the q channels for
   0 <= t < 10 pi (five periods), 0 after; the measured ||v||_2 / ||w||_2 over the horizon plus
   the dissipation bound of the tail (int_T^inf |v|^2 <= V(T) = xi(T)' P xi(T) since w = 0 after
   10 pi) must stay below gamma.

A fuzzy Lyapunov certificate (lyapunov "fuzzy", docs/fuzzy.md section 13) holds only inside its
region: the closed-loop states with V(xi) = xi' P(h) xi below the certificate's `level`, under
|w| <= w_max. Both scenarios are then run from inside it, and checked to stay there:
1. regulation from x(0) = rho x0 with the controller state that makes V smallest
   (x_c = -P22^-1 P21 x~, P at h(x0)), rho such that V(xi(0)) = REGION_SHARE level;
2. the L2-gain input scaled so that gamma^2 ||w||_2^2 = REGION_SHARE level (and |w| <= w_max);
along both, max V(xi(t)) / level <= 1 and max_t max_k |h_k dot(t)| <= phi (from the simulated
state and its derivative) are checks, as is the measured ratio.

Plots (one figure, `-responses.png`): the regulation (states, control) and the disturbance
response of scenario 2 (w and y, u, |v| with the running ratio ||v||/||w||), time in s; the
states of eq. 31 carry no physical unit (the paper gives none), the axes say so.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from problems.zerar import NonlinearPlant, named_plant
from synth import ts_dofc
from synth.artifact import Artifact
from synth.spec import check_fields, vector
from synth.ts_model import TSModel, membership_rates
from verify import Check, Outcome, at_most
from verify import plots as plotting
from verify.metrics import l2_norm, settling_time
from verify.sim import simulate

REGION_SHARE = 0.5         # a fuzzy certificate's scenarios start at / spend this share of its level
REGULATION_T_S = 40.0
GAIN_W_AMPLITUDE = 0.5
GAIN_W_END_S = 10.0 * math.pi
GAIN_T_S = 200.0
SETTLING_FRACTION = 0.02
CONVERGED_FRACTION = 1e-3
MODEL_EXACT_TOL = 1e-12     # |T-S model - plant| at the visited states (round-off of the blend)
POINTS = 4001
RTOL, ATOL = 1e-8, 1e-10
DIVERGENCE = 1e3            # |closed-loop state| beyond this times max(1, |x(0)|) counts as diverged
DEFAULT_X0_DOC = ("x0_i = +-1 with alternating signs ([1, -1] for two states); with state_bounds, "
                  "x0_i = hi_i / 2 for even i and lo_i / 2 for odd i (inside the model's region)")


@dataclasses.dataclass(frozen=True)
class PremiseReadout:
    """How the controller gets each premise state from the measured y: x[s] = y[row] / gain."""
    rows: dict                  # premise state -> (row of y, gain)
    unmeasured: tuple           # premise states no row of C reads

    @property
    def measured(self) -> bool:
        return not self.unmeasured

    def premise_states(self, y: np.ndarray, n_states: int) -> np.ndarray:
        """A state vector carrying what y says about the premise states (the other entries are
        0 and unused: memberships read only the premise states)."""
        x = np.zeros(n_states)
        for s, (row, gain) in self.rows.items():
            x[s] = y[row] / gain
        return x

    def describe(self) -> str:
        read = [f"x{s + 1} = y{row + 1}" + ("" if gain == 1.0 else f" / {gain:g}")
                for s, (row, gain) in sorted(self.rows.items())]
        missing = [f"x{s + 1} not measured" for s in self.unmeasured]
        return ", ".join(read + missing)


def premise_readout(model) -> PremiseReadout:
    """For each premise state s, a row of C equal to gain * e_s' in every rule (gain != 0)."""
    rows, unmeasured = {}, []
    for s in sorted({prem.state for prem in model.premises}):
        found = None
        for row in range(model.n_outputs):
            c_rows = np.array([rule.C[row] for rule in model.rules])
            gain = float(c_rows[0, s])
            scale = max(1.0, float(np.abs(c_rows).max()))
            if gain == 0.0 or not np.allclose(c_rows, c_rows[0], rtol=0.0, atol=1e-12 * scale):
                continue
            others = np.delete(c_rows[0], s)
            if np.all(np.abs(others) <= 1e-12 * scale):
                found = (row, gain)
                break
        if found is None:
            unmeasured.append(s)
        else:
            rows[s] = found
    return PremiseReadout(rows, tuple(unmeasured))


def default_initial_state(model: TSModel) -> np.ndarray:
    """The regulation's x(0) when the scenario gives none (DEFAULT_X0_DOC)."""
    n = model.n_states
    signs = np.array([1.0 if i % 2 == 0 else -1.0 for i in range(n)])
    if model.state_bounds is None:
        return signs
    lo, hi = model.state_bounds[:, 0], model.state_bounds[:, 1]
    return np.where(signs > 0, 0.5 * hi, 0.5 * lo)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """The plant (None: the exact T-S model) and the regulation's initial state."""
    plant: NonlinearPlant | None
    initial_state: np.ndarray


def parse_scenario(raw: Any, model: TSModel, field: str = "scenario") -> Scenario:
    """Validate a catalog scenario (module docstring) against the artifact's model.

    Parameters
    ----------
    raw : dict
        `plant` and `initial_state`, both optional.
    model : TSModel
        The model the controller was designed on.
    field : str
        The dotted name errors are reported under.

    Returns
    -------
    Scenario

    Raises
    ------
    SpecError
        An unknown field or plant name, or an initial state that is not a vector of the model's
        dimension.
    """
    check_fields(raw, field, set(), {"plant", "initial_state"})
    plant = named_plant(raw["plant"], f"{field}.plant") if raw.get("plant") is not None else None
    if raw.get("initial_state") is None:
        x0 = default_initial_state(model)
    else:
        x0 = vector(raw["initial_state"], f"{field}.initial_state", length=model.n_states)
    return Scenario(plant, x0)


@dataclasses.dataclass
class ClosedLoop:
    """The pieces of one artifact needed to simulate it. `lyapunov_p` holds P (common) or the P_k
    of P(h) = sum_k h_k P_k (fuzzy), on xi = [x_e, x_u, x, x_c]; `region` is a fuzzy certificate's."""
    spec: ts_dofc.DofcSpec
    controller: ts_dofc.FuzzyController | ts_dofc.FuzzyLyapunovController
    controller_input: str
    gamma: float
    lyapunov_p: list
    plant: NonlinearPlant | None     # None: the exact T-S model
    readout: PremiseReadout
    region: dict | None = None

    @property
    def where(self) -> str:
        return "exact T-S model" if self.plant is None else f"plant {self.plant.name}"

    def lyapunov_at(self, h: np.ndarray) -> np.ndarray:
        """P(h) (P itself for a common Lyapunov function)."""
        if len(self.lyapunov_p) == 1:
            return self.lyapunov_p[0]
        return sum(hk * pk for hk, pk in zip(h, self.lyapunov_p))

    def memberships(self, x: np.ndarray) -> np.ndarray:
        """h as the controller sees it (premises read from y; for eq. 31 the state's own)."""
        return self.spec.ts_model.memberships(x)

    def value(self, xi: np.ndarray, x: np.ndarray) -> float:
        """V(xi) = xi' P(h(x)) xi."""
        return float(xi @ self.lyapunov_at(self.memberships(x)) @ xi)


@dataclasses.dataclass
class Response:
    """One simulated run of the closed loop, sampled on its time grid."""
    t: np.ndarray
    x: np.ndarray           # plant state (len(t), n)
    u: np.ndarray           # (len(t), m)
    v: np.ndarray           # weighted outputs (len(t), q + m)
    w: np.ndarray           # exogenous input (len(t), q)
    y: np.ndarray           # measured output (len(t), q)
    xi: np.ndarray          # closed-loop state [x_e, x_u, x, x_c] (len(t), N)
    xdot: np.ndarray        # plant state derivative (len(t), n)
    ok: bool = True         # simulated to the end (no solver failure, no divergence)
    message: str = ""

    @property
    def xi_end(self) -> np.ndarray:
        return self.xi[-1]


def load_closed_loop(artifact: Artifact, plant: NonlinearPlant | None = None) -> ClosedLoop:
    """The closed loop of an artifact on `plant` (None: the exact T-S model of its spec)."""
    spec = ts_dofc.parse_spec(artifact.spec)
    cert = artifact.certificate
    if artifact.controller.get("form") == "fuzzy-lyapunov":
        controller = ts_dofc.FuzzyLyapunovController.from_json(artifact.controller, ts_dofc.extended_rules(spec))
        lyapunov_p = [np.atleast_2d(np.array(p, dtype=float)) for p in cert["P"]]
        region = cert["region"]
    else:
        controller = ts_dofc.FuzzyController.from_json(artifact.controller)
        lyapunov_p = [np.atleast_2d(np.array(cert["P"], dtype=float))]
        region = None
    return ClosedLoop(spec, controller, artifact.controller["input"], float(cert["gamma"]), lyapunov_p, plant,
                      premise_readout(spec.ts_model), region)


def _plant(loop: ClosedLoop):
    """(f(t, x, u, params), y(x)): the named plant, else the blended T-S model."""
    if loop.plant is not None:
        return loop.plant.rhs, loop.plant.output
    model = loop.spec.ts_model

    def ts_rhs(t: float, x: np.ndarray, u: np.ndarray, params=None) -> np.ndarray:
        return model.a(x) @ x + model.b(x) @ np.atleast_1d(u)
    return ts_rhs, lambda x: model.c(x) @ x


def simulate_loop(loop: ClosedLoop, x0: np.ndarray, w_of_t, t_end: float, breaks=(),
                  points: int = POINTS, xc0: np.ndarray | None = None) -> Response:
    """Plant + controller + weights, closed-loop state [x, x_c, x_e, x_u]; the weights only
    produce v, they are not fed back. w_of_t is the scenario's exogenous input (the params);
    xc0 the controller's initial state (default: at rest)."""
    spec = loop.spec
    model = spec.ts_model
    plant, output = _plant(loop)
    We, Wu = spec.weight_e, spec.weight_u
    n, ne = model.n_states, We.A.shape[0]
    nc = loop.controller.order

    def signals(t, s, w_of_t):
        x, xc = s[:n], s[n:n + nc]
        y = output(x)
        w = np.atleast_1d(w_of_t(t))
        e = w - y
        y_c = e if loop.controller_input == "e" else y
        h = model.memberships(loop.readout.premise_states(y, n))     # scheduled on what y says
        Ac, Bc, Cc, Dc = loop.controller.blended(h)
        u = Cc @ xc + Dc @ y_c
        return x, xc, y, y_c, e, u, w, Ac, Bc

    def rhs(t, s, w_of_t):
        x, xc, y, y_c, e, u, w, Ac, Bc = signals(t, s, w_of_t)
        xe, xu = s[n + nc:n + nc + ne], s[n + nc + ne:]
        return np.concatenate([plant(t, x, u, None), Ac @ xc + Bc @ y_c, We.A @ xe + We.B @ e,
                               Wu.A @ xu + Wu.B @ u])

    xc_start = np.zeros(nc) if xc0 is None else np.asarray(xc0, dtype=float)
    s0 = np.concatenate([x0, xc_start, np.zeros(ne + Wu.A.shape[0])])
    result = simulate(rhs, s0, t_end, params=w_of_t, t_eval=np.linspace(0.0, t_end, points), breaks=breaks,
                      method="Radau", rtol=RTOL, atol=ATOL,
                      diverge_at=DIVERGENCE * max(1.0, float(np.linalg.norm(s0))))
    rows = {"x": [], "u": [], "v": [], "w": [], "y": [], "xi": [], "xdot": []}
    for ti, si in zip(result.t, result.x):
        x, xc, y, y_c, e, u, w, _, _ = signals(ti, si, w_of_t)
        xe, xu = si[n + nc:n + nc + ne], si[n + nc + ne:]
        rows["x"].append(x)
        rows["u"].append(u)
        rows["v"].append(np.concatenate([We.C @ xe + We.D @ e, Wu.C @ xu + Wu.D @ u]))
        rows["w"].append(w)
        rows["y"].append(y)
        rows["xi"].append(np.concatenate([xe, xu, x, xc]))
        rows["xdot"].append(plant(ti, x, u, None))
    return Response(result.t, *(np.array(rows[k]) for k in ("x", "u", "v", "w", "y", "xi", "xdot")),
                    result.ok, result.message)


@dataclasses.dataclass
class RegionTrace:
    """How far a run went towards the edge of a fuzzy certificate's region."""
    value_share: float      # max_t V(xi(t)) / level
    rate: float             # max_t max_k |h_k dot(t)|


def region_trace(loop: ClosedLoop, resp: Response) -> RegionTrace:
    """max V / level and max |h dot| along a run (the premises of the plant's own state)."""
    model = loop.spec.ts_model
    level = float(loop.region["level"])
    values = [loop.value(xi, x) for xi, x in zip(resp.xi, resp.x)]
    rates = [float(np.max(np.abs(membership_rates(model, x, xd)))) for x, xd in zip(resp.x, resp.xdot)]
    return RegionTrace(max(values) / level if resp.ok else math.inf, max(rates) if resp.ok else math.inf)


def quietest_start(loop: ClosedLoop, x0: np.ndarray) -> tuple[np.ndarray, float]:
    """(x_c, V) with x_c = -P22^-1 P21 xi~ the controller state that makes V(xi~, x_c) smallest
    for the extended state xi~ = [0, 0, x0] (weights at rest), P at h(x0): V = xi~' (P11 -
    P12 P22^-1 P21) xi~."""
    n_ext = loop.spec.weight_e.A.shape[0] + loop.spec.weight_u.A.shape[0] + len(x0)
    xi_ext = np.concatenate([np.zeros(n_ext - len(x0)), x0])
    P = loop.lyapunov_at(loop.memberships(x0))
    xc = -np.linalg.solve(P[n_ext:, n_ext:], P[n_ext:, :n_ext] @ xi_ext)
    xi = np.concatenate([xi_ext, xc])
    return xc, float(xi @ P @ xi)


@dataclasses.dataclass
class RegulationMetrics:
    """Scenario 1's figures: reported, not checked (no bound follows from the certificate)."""
    x0: np.ndarray
    settling_time_s: float
    control_l2: float
    control_peak: float
    final_state_norm: float


def regulation(loop: ClosedLoop, x0: np.ndarray, xc0: np.ndarray | None = None
               ) -> tuple[Response, RegulationMetrics]:
    """Scenario 1: from x(0) = x0 (controller state xc0, default at rest) with w = 0 for
    REGULATION_T_S seconds."""
    x0 = np.asarray(x0, dtype=float)
    q = loop.spec.ts_model.n_outputs
    resp = simulate_loop(loop, x0, lambda t: np.zeros(q), REGULATION_T_S, xc0=xc0)
    tol = SETTLING_FRACTION * float(np.max(np.abs(x0)))
    final = float(np.linalg.norm(resp.x[-1])) if resp.ok else float("inf")
    metrics = RegulationMetrics(x0, settling_time(resp.t, resp.x, tol), l2_norm(resp.t, resp.u),
                                float(np.max(np.abs(resp.u))), final)
    return resp, metrics


def gain_input(n_w: int = 1, amplitude: float = GAIN_W_AMPLITUDE):
    """w(t) = amplitude sin t / sqrt(n_w) on every channel for t < 10 pi, then 0 (||w(t)|| as
    for n_w = 1)."""
    scale = amplitude / math.sqrt(n_w)

    def w(t: float) -> np.ndarray:
        return np.full(n_w, scale * math.sin(t) if t < GAIN_W_END_S else 0.0)
    return w


def gain_amplitude(loop: ClosedLoop) -> float:
    """0.5 for a common certificate; for a fuzzy one the amplitude a with gamma^2 ||w||_2^2 =
    REGION_SHARE level (||w||_2^2 = a^2 5 pi for five periods of a sin t), at most w_max."""
    if loop.region is None:
        return GAIN_W_AMPLITUDE
    energy = REGION_SHARE * float(loop.region["level"]) / loop.gamma ** 2
    return min(math.sqrt(energy / (0.5 * GAIN_W_END_S)), float(loop.region["disturbance_peak_bound"]),
               GAIN_W_AMPLITUDE)


@dataclasses.dataclass
class GainMetrics:
    """Scenario 2's measured L2 gain, with and without the certified tail."""
    v_l2: float
    w_l2: float
    tail_bound: float       # sqrt(V(T)) bounds the L2 norm of v after T (w = 0 there)
    ratio: float            # ||v||_2 / ||w||_2 on [0, T]
    ratio_bound: float      # sqrt(||v||^2 + V(T)) / ||w||_2: bounds the ratio on [0, inf)
    amplitude: float        # of w


def l2_gain(loop: ClosedLoop) -> tuple[Response, GainMetrics]:
    """Scenario 2: from rest under `gain_input`, with the certified tail bound."""
    model = loop.spec.ts_model
    amplitude = gain_amplitude(loop)
    resp = simulate_loop(loop, np.zeros(model.n_states), gain_input(model.n_outputs, amplitude), GAIN_T_S,
                         breaks=(GAIN_W_END_S,))
    v2, w2 = l2_norm(resp.t, resp.v), l2_norm(resp.t, resp.w)
    if not resp.ok:
        return resp, GainMetrics(v2, w2, math.inf, math.inf, math.inf, amplitude)
    tail = max(loop.value(resp.xi_end, resp.x[-1]), 0.0)
    return resp, GainMetrics(v2, w2, math.sqrt(tail), v2 / w2, math.sqrt(v2 ** 2 + tail) / w2, amplitude)


STATE_UNIT = "[-]"          # eq. 31 is given without physical units


def plot_responses(responses: dict[str, Response], title: str, disturbance: Response | None = None,
                   disturbance_title: str = ""):
    """Left: x_1..x_n and u_1..u_m of each response, one row each. Right (with `disturbance`):
    the disturbance response -- w and y, u, and |v| with the running ratio ||v||/||w||."""
    first = next(iter(responses.values()))
    n, m = first.x.shape[1], first.u.shape[1]
    names = [f"x{i + 1} {STATE_UNIT}" for i in range(n)] + (
        [f"u {STATE_UNIT}"] if m == 1 else [f"u{i + 1} {STATE_UNIT}" for i in range(m)])
    rows = len(names)
    cols = 1 if disturbance is None else 2
    fig, axes = plotting.figure(rows, cols, size=(7 * cols, 2.3 * rows))
    grid = np.asarray(axes).reshape(rows, cols)
    for label, resp in responses.items():
        signals = np.hstack([resp.x, resp.u])
        for k in range(rows):
            grid[k, 0].plot(resp.t, signals[:, k], label=label)
    for k, name in enumerate(names):
        ax = grid[k, 0]
        ax.set_ylabel(name)
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    grid[0, 0].set_title(title, fontsize=9)
    if disturbance is not None:
        d = disturbance
        panels = [grid[k, 1] for k in range(rows)]
        for j in range(d.w.shape[1]):
            panels[0].plot(d.t, d.w[:, j], label=f"w{j + 1} (reference / disturbance)")
            panels[0].plot(d.t, d.y[:, j], label=f"y{j + 1} = x1")
        panels[0].set_ylabel(f"w, y {STATE_UNIT}")
        for j in range(d.u.shape[1]):
            panels[min(1, rows - 1)].plot(d.t, d.u[:, j], label=f"u{j + 1}", color="C2")
        panels[min(1, rows - 1)].set_ylabel(f"u {STATE_UNIT}")
        vnorm = np.linalg.norm(d.v, axis=1)
        dt = np.diff(d.t, prepend=d.t[0])
        running = np.sqrt(np.cumsum(vnorm ** 2 * dt)) / np.maximum(np.sqrt(np.cumsum(np.sum(d.w ** 2, axis=1) * dt)),
                                                                     1e-300)
        last = panels[-1] if rows > 2 else panels[min(1, rows - 1)]
        last.plot(d.t, vnorm, label="|v(t)| (weighted outputs)", color="C3")
        twin = last.twinx()
        twin.plot(d.t, running, label="running ||v||_2 / ||w||_2", color="C4", linestyle="--")
        twin.set_ylabel("ratio [-]")
        twin.legend(loc="lower right", fontsize=7)
        last.set_ylabel(f"|v| {STATE_UNIT}")
        for ax in panels:
            ax.set_xlabel("t [s]")
            ax.grid(True, alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="upper right", fontsize=7)
        panels[0].set_title(disturbance_title, fontsize=9)
        for ax in panels[2:-1]:
            ax.set_visible(False)
    return fig


def verify(artifact: Artifact, scenario: dict, plots_dir: Path | None) -> Outcome:
    """Simulate the artifact's closed loop in the catalog's scenario and check its promises.

    Parameters
    ----------
    artifact : Artifact
        A `ts-hinf-dofc` artifact.
    scenario : dict
        The catalog entry's scenario (module docstring); {} for a custom spec.
    plots_dir : Path or None
        Where to write the regulation plot (None: no plot).

    Returns
    -------
    Outcome
        The checks (module docstring), the plot, and the measured settling time, control effort
        and L2 gain as metrics.
    """
    spec = ts_dofc.parse_spec(artifact.spec)
    scene = parse_scenario(scenario, spec.ts_model)
    checks = []
    if scene.plant is not None:
        misfit = scene.plant.misfit(spec.ts_model)
        checks.append(Check(f"the scenario's plant {scene.plant.name} fits the model", misfit or "fits",
                            "same states, inputs and outputs", misfit is None))
        if misfit is not None:
            return Outcome(checks)
    loop = load_closed_loop(artifact, scene.plant)
    readout = loop.readout
    checks.append(Check("the controller's premises are measured (read from y by a row of C)", readout.describe(),
                        "every premise state", readout.measured))
    if not readout.measured:
        return Outcome(checks)
    where = loop.where
    x0, xc0, inside = scene.initial_state, None, ""
    if loop.region is not None:
        # start inside the region: x0 scaled so that V = REGION_SHARE level with the quietest x_c
        _, value_unit = quietest_start(loop, x0)
        scale = math.sqrt(REGION_SHARE * float(loop.region["level"]) / value_unit)
        x0 = scale * x0
        xc0, _ = quietest_start(loop, x0)
        inside = f" (scaled by {scale:.3g} into the certificate's region, x_c(0) minimising V)"
    resp, reg = regulation(loop, x0, xc0)
    x0_text = f"[{', '.join(f'{v:.4g}' for v in reg.x0)}]"
    if not resp.ok:
        checks.append(Check(f"regulation from x(0) = {x0_text} simulated to {REGULATION_T_S:g} s", resp.message,
                            "completed", False))
    checks.append(at_most(f"regulation from x(0) = {x0_text}{inside} on the {where}: |x({REGULATION_T_S:g} s)|",
                          reg.final_state_norm, CONVERGED_FRACTION * float(np.linalg.norm(reg.x0))))
    if scene.plant is not None:
        checks.append(at_most(f"T-S model = plant {scene.plant.name} along the regulation run",
                              scene.plant.model_error(spec.ts_model, resp.x[::40]), MODEL_EXACT_TOL))
    gresp, gain = l2_gain(loop)
    if not gresp.ok:
        checks.append(Check(f"L2-gain run simulated to {GAIN_T_S:g} s", gresp.message, "completed", False))
    w_text = f"w = {gain.amplitude:.4g} sin t for 5 periods"
    checks += [
        at_most(f"||v||_2/||w||_2 on the {where}, {w_text} (measured, <= gamma)", gain.ratio, loop.gamma),
        at_most("same ratio with the certified tail sqrt(V(T)) added (bound on [0, inf))",
                gain.ratio_bound, loop.gamma),
    ]
    metrics = {"settling_time_s": reg.settling_time_s, "control_l2": reg.control_l2,
               "control_peak": reg.control_peak, "l2_gain_measured": gain.ratio}
    if loop.region is not None:
        phi = float(loop.region["membership_rate_bound"])
        for label, run in (("regulation", resp), ("L2-gain run", gresp)):
            trace = region_trace(loop, run)
            checks += [at_most(f"{label} stays in the region: max V(xi(t)) / level", trace.value_share, 1.0),
                       at_most(f"{label} stays where the rate bound holds: max |h_k dot(t)| <= phi",
                               trace.rate, phi)]
            metrics[f"{label} max V/level"] = trace.value_share
            metrics[f"{label} max |h dot|"] = trace.rate
    plots = []
    if plots_dir is not None:
        fig = plot_responses({artifact.problem: resp},
                             f"{artifact.problem}: regulation from x(0) = {x0_text}, gamma = {loop.gamma:.4f}\n"
                             f"settling (2 %) {reg.settling_time_s:.3g} s, ||u||_2 = {reg.control_l2:.4g}, "
                             f"max |u| = {reg.control_peak:.4g}",
                             gresp, f"disturbance response: {w_text} from rest, ||v||_2/||w||_2 = {gain.ratio:.4f}")
        plots.append(plotting.save(fig, plots_dir, artifact, "responses", dpi=110))
    return Outcome(checks, plots, metrics)


@dataclasses.dataclass
class CaseComparison:
    """Regulation of two artifacts from the same x(0) (Zerar's [1, -1]: the paper's Fig. 3)."""
    names: tuple[str, str]
    settling_time_s: tuple[float, float]
    control_l2: tuple[float, float]
    control_peak: tuple[float, float]
    plot: Path | None


def compare_cases(first: Artifact | dict, second: Artifact | dict, scenario: dict,
                  plots_dir: Path | None = None) -> CaseComparison:
    """Regulation of two artifacts in one scenario (plant and x(0)): the paper's Fig. 3 for
    zerar-ts-case1 against zerar-ts-case2 in their catalog scenario."""
    arts = [a if isinstance(a, Artifact) else Artifact.from_dict(a) for a in (first, second)]
    scene = parse_scenario(scenario, ts_dofc.parse_spec(arts[0].spec).ts_model)
    loops = [load_closed_loop(a, scene.plant) for a in arts]
    x0 = scene.initial_state
    runs = [regulation(loop, x0) for loop in loops]
    plot = None
    if plots_dir is not None:
        fig = plot_responses({a.problem: r[0] for a, r in zip(arts, runs)},
                             f"Stabilisation from x(0) = {x0.tolist()} (cf. the paper's Fig. 3)")
        plot = plotting.save(fig, plots_dir, arts[0], f"vs-{arts[1].problem}-{arts[1].digest[:12]}", dpi=110)
    return CaseComparison((arts[0].problem, arts[1].problem),
                          (runs[0][1].settling_time_s, runs[1][1].settling_time_s),
                          (runs[0][1].control_l2, runs[1][1].control_l2),
                          (runs[0][1].control_peak, runs[1][1].control_peak), plot)
