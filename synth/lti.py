"""Small LTI tools in plain numpy/scipy, used to re-check certificates independently of the LMIs.

hinf_norm(A, B, C, D) is the peak over frequency of the largest singular value of
G(jw) = C (jwI - A)^{-1} B + D, computed with the Hamiltonian test of Boyd, Balakrishnan (1990)
and Bruinsma, Steinbuch (1990): gamma > sigma_max(D) is a singular value of G(jw) exactly when
jw is an eigenvalue of

    H(gamma) = [[ A + B R^-1 D' C,        B R^-1 B'            ],
                [ -C' (I + D R^-1 D') C,  -(A + B R^-1 D' C)'  ]],   R = gamma^2 I - D' D.

Diagnoses before a solve (`uncontrollable_modes`, `unobservable_modes`) use the
Popov-Belevitch-Hautus test: a mode s of A is uncontrollable from B when [A - sI, B] loses rank,
unobservable from C when [A - sI; C] does; (A, B) is stabilisable iff no mode with Re s >= 0 is
uncontrollable, (C, A) detectable iff none is unobservable.
"""
from __future__ import annotations

import numpy as np

# A PBH rank drop: the smallest singular value of [A - sI, B] below this fraction of
# max(1, ||A||, ||B||) -- about 4.5e6 machine epsilons, far above rounding, far below a real mode.
PBH_RTOL = 1e-9


def sigma_max(a, b, c, d, omega: float) -> float:
    """Largest singular value of G(j omega)."""
    n = a.shape[0]
    g = c @ np.linalg.solve(1j * omega * np.eye(n) - a, b) + d
    return float(np.linalg.svd(g, compute_uv=False)[0])


def worst_input_direction(a, b, c, d, omega: float) -> np.ndarray:
    """The top right singular vector v of G(j omega) (complex, |v| = 1): |G(j omega) v| =
    sigma_max. The input sum_k |v_k| sin(omega t + arg v_k) e_k is the one G amplifies most."""
    n = a.shape[0]
    g = c @ np.linalg.solve(1j * omega * np.eye(n) - a, b) + d
    return np.linalg.svd(g)[2][0].conj()


def hinf_norm(a, b, c, d=None, *, rel_tol: float = 1e-9, max_iter: int = 100) -> float:
    """H-infinity norm of a stable continuous-time system (inf if A is not Hurwitz)."""
    a, b, c = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (a, b, c))
    d = np.zeros((c.shape[0], b.shape[1])) if d is None else np.atleast_2d(np.asarray(d, dtype=float))
    poles = np.linalg.eigvals(a)
    if np.max(poles.real) >= 0:
        return float("inf")
    lower = _lower_bound(a, b, c, d)
    for _ in range(max_iter):
        gamma = (1.0 + 2.0 * rel_tol) * lower
        r = gamma ** 2 * np.eye(d.shape[1]) - d.T @ d
        r_inv = np.linalg.inv(r)
        a_h = a + b @ r_inv @ d.T @ c
        h = np.block([[a_h, b @ r_inv @ b.T],
                      [-c.T @ (np.eye(d.shape[0]) + d @ r_inv @ d.T) @ c, -a_h.T]])
        eig = np.linalg.eigvals(h)
        # Near the peak the crossing pair nearly coalesces and rounding pushes it off the axis by
        # O(sqrt(eps)); a per-eigenvalue relative test keeps it.
        on_axis = np.abs(eig.real) < 1e-6 * np.maximum(1.0, np.abs(eig))
        omegas = np.sort(np.abs(eig[on_axis].imag))
        if omegas.size == 0:
            return gamma
        omegas = np.unique(np.round(omegas, 12))
        mids = 0.5 * (omegas[:-1] + omegas[1:]) if omegas.size > 1 else omegas
        new_lower = max(sigma_max(a, b, c, d, w) for w in mids)
        if new_lower <= lower * (1.0 + rel_tol):
            return gamma
        lower = new_lower
    return (1.0 + 2.0 * rel_tol) * lower


def _lower_bound(a, b, c, d) -> float:
    """max of sigma_max over infinite frequency (D), DC and the located peak (BBBS's start)."""
    return max(float(np.linalg.svd(d, compute_uv=False)[0]), sigma_max(a, b, c, d, 0.0),
               sigma_max(a, b, c, d, peak_frequency(a, b, c, d)))


def peak_frequency(a, b, c, d=None, *, points: int = 400) -> float:
    """The frequency w > 0 [rad/s] at which sigma_max(G(jw)), G(s) = C (sI - A)^{-1} B + D, peaks.

    A log grid from min|pole| / 100 to max|pole| * 100 (plus the poles' magnitudes and imaginary
    parts, where resonances sit) locates the peak; a bounded Brent search between the grid
    neighbours of the three best points refines it. A peak at DC returns the grid's low end (a
    burst needs a frequency above 0); on such a plant sigma_max is flat there anyway.
    """
    from scipy.optimize import minimize_scalar

    a, b, c = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (a, b, c))
    d = np.zeros((c.shape[0], b.shape[1])) if d is None else np.atleast_2d(np.asarray(d, dtype=float))
    poles = np.linalg.eigvals(a)
    magnitudes = np.abs(poles[np.abs(poles) > 1e-12])
    low = float(magnitudes.min()) / 100 if magnitudes.size else 1e-3
    high = float(magnitudes.max()) * 100 if magnitudes.size else 1e3
    grid = np.logspace(np.log10(low), np.log10(high), points)
    extra = np.concatenate([magnitudes, np.abs(poles.imag)])
    grid = np.unique(np.concatenate([grid, extra[(extra > low) & (extra < high)]]))
    values = np.array([sigma_max(a, b, c, d, w) for w in grid])
    best_w, best = float(grid[int(np.argmax(values))]), float(values.max())
    for i in np.argsort(values)[-3:]:
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        r = minimize_scalar(lambda w: -sigma_max(a, b, c, d, w), bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-10 * hi})
        if -float(r.fun) > best:
            best_w, best = float(r.x), -float(r.fun)
    return best_w


def _pbh_rank_deficient(a: np.ndarray, b: np.ndarray, s: complex) -> bool:
    """True when [A - sI, B] has rank below n (its n-th singular value is negligible)."""
    n = a.shape[0]
    singular = np.linalg.svd(np.hstack([a - s * np.eye(n), b]), compute_uv=False)
    scale = max(1.0, float(np.linalg.norm(a, 2)), float(np.linalg.norm(b, 2)) if b.size else 0.0)
    return bool(singular[n - 1] < PBH_RTOL * scale)


def uncontrollable_modes(a, b, *, unstable_only: bool = True) -> list[complex]:
    """The modes s of A (Re s >= 0 only, by default) that [A - sI, B] cannot control (PBH)."""
    a, b = np.atleast_2d(np.asarray(a, dtype=float)), np.asarray(b, dtype=float).reshape(len(a), -1)
    modes = []
    for s in _distinct(np.linalg.eigvals(a)):
        if unstable_only and s.real < 0:
            continue
        if _pbh_rank_deficient(a, b, s):
            modes.append(complex(s))
    return modes


def unobservable_modes(a, c, *, unstable_only: bool = True) -> list[complex]:
    """The modes s of A (Re s >= 0 only, by default) that C cannot see (PBH on [A - sI; C])."""
    a = np.atleast_2d(np.asarray(a, dtype=float))
    c = np.asarray(c, dtype=float).reshape(-1, len(a))
    return [s.conjugate() for s in uncontrollable_modes(a.T, c.T, unstable_only=unstable_only)]


def _distinct(eigenvalues: np.ndarray) -> list[complex]:
    """Eigenvalues with repeats (to 1e-9 relative) removed; one of each conjugate pair kept."""
    out: list[complex] = []
    for s in sorted(eigenvalues, key=lambda z: (z.real, z.imag)):
        if s.imag < 0 and any(abs(s.conjugate() - t) <= 1e-9 * max(1.0, abs(s)) for t in eigenvalues):
            continue
        if not any(abs(s - t) <= 1e-9 * max(1.0, abs(s)) for t in out):
            out.append(complex(s))
    return out


def format_mode(s: complex) -> str:
    """A mode as a user reads it: 's = 1', 's = 0.5 +/- 2j'."""
    if abs(s.imag) <= 1e-12 * max(1.0, abs(s)):
        return f"s = {s.real:.6g}"
    return f"s = {s.real:.6g} +/- {abs(s.imag):.6g}j"


# --- a generalised plant from a spec ----------------------------------------------------------------

def parse_plant(raw: dict, *, measured: bool, max_states: int, max_channels: int, knobs: set[str]) -> dict:
    """The matrices of a generalised plant from a spec, shapes checked, SpecError naming the field.

    Either the blocks themselves -- A, B1, B2, C1, D12 (and C2, D21 when `measured`), with D11 (and
    D22) zero when omitted -- or python-control's partition: `plant` {A, B, C, D} with `ncon`
    (the last inputs are the controls) and, when `measured`, `nmeas` (the last outputs are the
    measurements), so a `control.StateSpace` can stand for the plant. `knobs` are the kind's other
    (optional) fields. Returns the blocks as arrays: A, B1, B2, C1, D11, D12 (+ C2, D21, D22).
    More than `max_states` states or `max_channels` inputs or outputs (each of w, u, z, y) is
    refused here, before any solver sees the plant: the SDPs grow as the square of these sizes.
    """
    from synth import spec as S
    from synth.errors import SpecError

    if "plant" in raw:
        sizes = {"ncon"} | ({"nmeas"} if measured else set())
        S.check_fields(raw, "", {"kind", "plant"} | sizes, knobs)
        S.check_fields(raw["plant"], "plant", {"A", "B", "C", "D"})
        a = S.matrix(raw["plant"]["A"], "plant.A", square=True)
        n = a.shape[0]
        if n > max_states:
            raise SpecError("plant.A", f"{n} states exceed the limit of {max_states} for this kind")
        b = S.matrix(raw["plant"]["B"], "plant.B", rows=n)
        c = S.matrix(raw["plant"]["C"], "plant.C", cols=n)
        d = S.matrix(raw["plant"]["D"], "plant.D", rows=c.shape[0], cols=b.shape[1])
        ncon = S.number(raw["ncon"], "ncon", low=1, high=b.shape[1] - 1, integer=True)
        nmeas = S.number(raw["nmeas"], "nmeas", low=1, high=c.shape[0] - 1, integer=True) if measured else 0
        nw, nz = b.shape[1] - ncon, c.shape[0] - nmeas
        out = {"A": a, "B1": b[:, :nw], "B2": b[:, nw:], "C1": c[:nz], "D11": d[:nz, :nw], "D12": d[:nz, nw:]}
        if measured:
            out.update(C2=c[nz:], D21=d[nz:, :nw], D22=d[nz:, nw:])
        _check_channels(out, max_channels, SpecError, in_plant=True)
        return out
    required = {"kind", "A", "B1", "B2", "C1", "D12"} | ({"C2", "D21"} if measured else set())
    S.check_fields(raw, "", required, knobs | {"D11"} | ({"D22"} if measured else set()))
    a = S.matrix(raw["A"], "A", square=True)
    n = a.shape[0]
    if n > max_states:
        raise SpecError("A", f"{n} states exceed the limit of {max_states} for this kind")
    b1, b2 = S.matrix(raw["B1"], "B1", rows=n), S.matrix(raw["B2"], "B2", rows=n)
    c1 = S.matrix(raw["C1"], "C1", cols=n)
    nw, nu, nz = b1.shape[1], b2.shape[1], c1.shape[0]
    out = {"A": a, "B1": b1, "B2": b2, "C1": c1,
           "D11": S.matrix(raw["D11"], "D11", rows=nz, cols=nw) if "D11" in raw else np.zeros((nz, nw)),
           "D12": S.matrix(raw["D12"], "D12", rows=nz, cols=nu)}
    if measured:
        c2 = S.matrix(raw["C2"], "C2", cols=n)
        ny = c2.shape[0]
        out.update(C2=c2, D21=S.matrix(raw["D21"], "D21", rows=ny, cols=nw),
                   D22=S.matrix(raw["D22"], "D22", rows=ny, cols=nu) if "D22" in raw else np.zeros((ny, nu)))
    _check_channels(out, max_channels, SpecError)
    return out


def _check_channels(blocks: dict, max_channels: int, error: type, in_plant: bool = False) -> None:
    """Refuse more than `max_channels` columns of B1, B2 or rows of C1 (and C2), naming the field
    the user wrote (`plant.B`, `plant.C` for python-control's partition)."""
    sizes = [("B1", "columns"), ("B2", "columns"), ("C1", "rows")] + ([("C2", "rows")] if "C2" in blocks else [])
    for block, what in sizes:
        count = blocks[block].shape[1 if what == "columns" else 0]
        if count > max_channels:
            field = ("plant.B" if block[0] == "B" else "plant.C") if in_plant else block
            raise error(field, f"{count} {what} of {block} exceed the limit of {max_channels} for this kind")
