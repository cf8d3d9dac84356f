"""Independent reference computations used only by the tests (never by the library)."""
from __future__ import annotations

import numpy as np
import scipy.linalg


def are_feasible(a, b1, b2, c1, d12, gamma) -> bool:
    """Does the H-infinity state-feedback ARE have a stabilising solution X >= 0 at gamma?

    A'X + XA + C1'C1 - (X B + S) R^{-1} (B'X + S') = 0 with B = [B1 B2], S = [0, C1'D12],
    R = diag(-gamma^2 I, D12'D12)  (D11 = 0), e.g. Zhou, Doyle, Glover, Robust and Optimal
    Control, ch. 16 (full information).
    """
    nw = b1.shape[1]
    b = np.hstack([b1, b2])
    r = scipy.linalg.block_diag(-gamma ** 2 * np.eye(nw), d12.T @ d12)
    s = np.hstack([np.zeros((a.shape[0], nw)), c1.T @ d12])
    try:
        x = scipy.linalg.solve_continuous_are(a, b, c1.T @ c1, r, s=s)
    except (np.linalg.LinAlgError, ValueError):
        return False
    if not np.all(np.isfinite(x)):
        return False
    x = 0.5 * (x + x.T)
    if np.linalg.eigvalsh(x)[0] < -1e-9 * max(1.0, np.abs(x).max()):
        return False
    a_cl = a - b @ np.linalg.solve(r, b.T @ x + s.T)
    return bool(np.max(np.linalg.eigvals(a_cl).real) < 0)


def are_gamma_bisection(a, b1, b2, c1, d12, low=1e-6, high=1e6, rel_tol=1e-7) -> float:
    """Optimal H-infinity state-feedback level by bisection on the ARE's solvability."""
    if not are_feasible(a, b1, b2, c1, d12, high):
        raise ValueError("not feasible even at the upper bracket")
    while high - low > rel_tol * high:
        mid = np.sqrt(low * high) if high / max(low, 1e-300) > 10 else 0.5 * (low + high)
        if are_feasible(a, b1, b2, c1, d12, mid):
            high = mid
        else:
            low = mid
    return high


def solver_constraint_matrix(constraint, backend: str) -> np.ndarray:
    """sym(smaller side - greater side) of a statement constraint's native object (cvxpy or PICOS),
    as the modelling layer evaluates it at the solution: what the solver itself was given, to
    compare with `synth.lmi.evaluate` (PICOS may store `0 <= t` as `t > 0`: read its sides)."""
    native = constraint.native
    if backend == "cvxpy":
        import cvxpy as cp
        value = np.atleast_2d(native.expr.value)
        value = -value if isinstance(native, cp.constraints.PSD) else value     # A << B is PSD(B - A)
    else:
        side = lambda e: np.atleast_2d(np.array(getattr(e, "np", e), dtype=float))  # noqa: E731
        value = side(native.smaller) - side(native.greater)
    return 0.5 * (value + value.T)


def assert_numpy_equals_solver(program, build, values, backend: str, params=None) -> dict:
    """The numpy evaluation of a written-once statement at the solver's values equals, constraint
    by constraint, the matrix the solver was given (to 1e-9 of its scale); returns the numpy
    matrices by constraint name, for further checks."""
    from synth import lmi

    numpy_matrices = lmi.evaluate(build, values) if params is None else lmi.evaluate(build, values, params)
    constraints = program.statement.constraints
    assert [c.name for c in constraints] == list(numpy_matrices)
    for c in constraints:
        native = solver_constraint_matrix(c, backend)
        scale = max(1.0, float(np.abs(native).max()))
        assert np.allclose(numpy_matrices[c.name], native, rtol=0, atol=1e-9 * scale), c.name
    return numpy_matrices
