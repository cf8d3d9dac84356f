"""python-control in and out: plants as `control.StateSpace`, controllers and closed loops back.

In: wherever a spec takes a plant, a `control.StateSpace` may stand (`synth.pipeline.solve`
turns it into `{"A", "B", "C", "D"}`), with `ncon` / `nmeas` as `control.hinfsyn` takes them:

    >>> P = control.ss(A, [B1, B2], [C1, C2], [[D11, D12], [D21, D22]])
    >>> artifact = solve({"kind": "hinf-output-feedback", "plant": P, "ncon": 1, "nmeas": 1})
    >>> K = controller_statespace(artifact)          # control.StateSpace (Ac, Bc, Cc, Dc)
    >>> CL = closed_loop_statespace(artifact)        # w -> z

Sign convention: every controller in an artifact is applied with a plus sign, u = K x (state
feedback) or u = Cc xc + Dc y (output feedback), i.e. `P.lft(K)` in python-control (positive feedback).
`control.lqr` returns the K of u = -K x: an artifact's K is minus that.

T-S controllers are returned as their rule matrices and a blending function
(`ts_pdc_controller`, `ts_dofc_controller`).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from synth.artifact import Artifact


def _artifact(artifact) -> Artifact:
    return artifact if isinstance(artifact, Artifact) else Artifact.from_dict(dict(artifact))


def _arrays(block: dict, names) -> list[np.ndarray]:
    return [np.atleast_2d(np.array(block[n], dtype=float)) for n in names]


def controller_statespace(artifact):
    """The controller of an LTI artifact as a `control.StateSpace` (u = output, positive feedback).

    `hinf-state-feedback`: the static gain u = K x (no states, D = K, input x).
    `hinf-output-feedback`: xc' = Ac xc + Bc y, u = Cc xc + Dc y (input y).
    """
    import control

    artifact = _artifact(artifact)
    if artifact.kind == "hinf-state-feedback":
        (k,) = _arrays(artifact.controller, ("K",))
        return control.ss(np.zeros((0, 0)), np.zeros((0, k.shape[1])), np.zeros((k.shape[0], 0)), k)
    if artifact.kind == "hinf-output-feedback":
        return control.ss(*_arrays(artifact.controller, ("Ac", "Bc", "Cc", "Dc")))
    raise ValueError(f"no LTI controller in a {artifact.kind!r} artifact (see ts_pdc_controller, ts_dofc_controller)")


def closed_loop_statespace(artifact):
    """The closed loop w -> z of an LTI artifact as a `control.StateSpace`."""
    import control

    artifact = _artifact(artifact)
    if artifact.kind == "hinf-state-feedback":
        spec = artifact.spec
        a, b1, b2, c1, d12 = _arrays(spec, ("A", "B1", "B2", "C1", "D12"))
        d11 = _arrays(spec, ("D11",))[0] if spec.get("D11") is not None else np.zeros((c1.shape[0], b1.shape[1]))
        (k,) = _arrays(artifact.controller, ("K",))
        return control.ss(a + b2 @ k, b1, c1 + d12 @ k, d11)
    if artifact.kind == "hinf-output-feedback":
        from synth.hinf_ofb import closed_loop, parse_spec
        spec = parse_spec(artifact.spec)
        return control.ss(*closed_loop(spec, *_arrays(artifact.controller, ("Ac", "Bc", "Cc", "Dc"))))
    raise ValueError(f"no LTI closed loop in a {artifact.kind!r} artifact")


@dataclasses.dataclass(frozen=True)
class FuzzyStateFeedback:
    """u = sum_j h_j(x) F_j x (PDC): the rule gains and the memberships of the plant's model."""
    gains: list[np.ndarray]
    memberships: Callable[[np.ndarray], np.ndarray]

    def gain(self, h: np.ndarray) -> np.ndarray:
        """The blended gain sum_j h_j F_j at memberships h."""
        return sum(hj * f for hj, f in zip(h, self.gains))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.gain(self.memberships(x)) @ x


def ts_pdc_controller(artifact) -> FuzzyStateFeedback:
    """The PDC controller of a `ts-pdc-state-feedback` artifact."""
    from synth.ts_model import parse_model

    artifact = _artifact(artifact)
    if artifact.kind != "ts-pdc-state-feedback":
        raise ValueError(f"not a ts-pdc-state-feedback artifact: {artifact.kind!r}")
    model = parse_model(artifact.spec["model"], "model")
    return FuzzyStateFeedback([np.atleast_2d(np.array(f, dtype=float)) for f in artifact.controller["F"]],
                              model.memberships)


@dataclasses.dataclass(frozen=True)
class FuzzyOutputFeedback:
    """The full-PDC controller of Zerar et al. (eq. 23): its rule matrices `rules`
    (`synth.ts_dofc.FuzzyController`: Ac[i][j][k], Bc[j][k], Cc[j][k], Dc[k]) and the memberships
    h(x) of the plant; `at(h)` is the blended LTI controller (a `control.StateSpace`) at
    memberships h, fed the signal named by `input` ("e" = w - y)."""
    rules: object
    input: str
    memberships: Callable[[np.ndarray], np.ndarray]

    def blended(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Ac(h), Bc(h), Cc(h), Dc(h)): the triple, double and single sums of eq. 23."""
        return self.rules.blended(np.asarray(h, dtype=float))

    def at(self, h: np.ndarray):
        import control
        return control.ss(*self.blended(h))


def ts_dofc_controller(artifact) -> FuzzyOutputFeedback:
    """The controller of a `ts-hinf-dofc` artifact as rule matrices plus blending."""
    from synth.ts_dofc import FuzzyController
    from synth.ts_model import parse_model

    artifact = _artifact(artifact)
    if artifact.kind != "ts-hinf-dofc":
        raise ValueError(f"not a ts-hinf-dofc artifact: {artifact.kind!r}")
    c = artifact.controller
    if c.get("form") == "fuzzy-lyapunov":
        # no rule matrices: its (Ac, Bc, Cc, Dc)(h) are rational in h (docs/fuzzy.md section 13)
        raise ValueError("a fuzzy-Lyapunov ts-hinf-dofc controller has no rule matrices: use "
                         "synth.ts_dofc.FuzzyLyapunovController.from_json(controller, rules).blended(h)")
    arr = lambda v: np.atleast_2d(np.array(v, dtype=float))  # noqa: E731
    rules = FuzzyController([[[arr(a) for a in aj] for aj in ai] for ai in c["Ac"]],
                            [[arr(b) for b in bj] for bj in c["Bc"]],
                            [[arr(x) for x in cj] for cj in c["Cc"]], [arr(d) for d in c["Dc"]])
    return FuzzyOutputFeedback(rules, c["input"], parse_model(artifact.spec["model"], "model").memberships)


# --- export ------------------------------------------------------------------------------------------

def flat_arrays(artifact) -> dict[str, np.ndarray]:
    """Every numeric entry of the controller and certificate as a named array
    (`controller.K`, `certificate.P`, `controller.Ac.0.1.1`, ...): what npz/mat files hold."""
    artifact = _artifact(artifact)
    out: dict[str, np.ndarray] = {}

    def walk(prefix: str, value) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}", v)
            return
        try:
            array = np.array(value, dtype=float)
        except (TypeError, ValueError):
            if isinstance(value, list):
                for i, v in enumerate(value):
                    walk(f"{prefix}.{i}", v)
            return
        out[prefix] = array

    walk("controller", artifact.controller)
    walk("certificate", artifact.certificate)
    return out
