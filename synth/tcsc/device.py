"""The TCSC as a device: its reactance X(alpha) and the firing-angle zones it may use.

Lakdja, "Transit power control using thyristor controlled series capacitors (TCSC)",
Mediterranean Journal of Measurement and Control 4(3): eq. 2-5 and section 5.2; docs/tcsc.md,
sections 1-2.

1. The reactance of a fixed capacitor -j X_C in parallel with a thyristor-controlled reactor as
   a function of the firing angle alpha in [90, 180] deg (eq. 3-5), its slope, its inverse,
   and its resonance angles; the standard formula with the capacitor-voltage transient
   (Fuerte-Esquivel, Acha, Ambriz-Perez 2000) for the resonance analysis.
2. Operating zones: a firing-angle range with a nominal angle, the reactance range it gives
   and its distance from resonance; the zones eq. 5 itself defines; the paper's two zones.

Sign convention (eq. 2): Z_TCSC = j X_TCSC, so X_TCSC < 0 is capacitive, > 0 inductive. A TCSC
in series with a branch enters the power flow as the branch's series reactance x_pu + X_TCSC.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import brentq

# Lakdja, section 5.2: X_L = 0.3 pu, X_C = 0.1 pu on S_b = 100 MVA.
DEFAULT_X_L_PU = 0.3
DEFAULT_X_C_PU = 0.1

# A thyristor-controlled reactor conducts symmetrically only for firing angles between full
# conduction (90 deg, measured from the zero crossing of the capacitor voltage) and blocking
# (180 deg); eq. 3 is written for that range.
ALPHA_FULL_CONDUCTION_DEG = 90.0
ALPHA_BLOCKED_DEG = 180.0

CAPACITIVE, INDUCTIVE = "capacitive", "inductive"

# Firing angles closer than this to a resonance of eq. 5 are refused (spec zones, insertions and
# `synth powerflow --tcsc`): X_TCSC grows like 1 / (alpha - alpha_r) there (with X_L = 0.1,
# X_C = 0.3 pu, alpha_r = 123.5932 deg: -954 pu at 123.6 deg), and verification demands this
# margin.
RESONANCE_TOLERANCE_DEG = 2.0


# --------------------------------------------------------------------------------------------
# 1. Reactance of the TCSC (eq. 3-5) and its derivative
# --------------------------------------------------------------------------------------------

def conduction_function(alpha_deg):
    """sigma(alpha) = 2 (pi - alpha) + sin(2 alpha), the TCR's conduction function (eq. 3).

    X_TCR = pi X_L / sigma: sigma = pi at full conduction (alpha = 90 deg, X_TCR = X_L) and
    sigma = 0 when blocked (alpha = 180 deg, X_TCR infinite). d sigma / d alpha = -4 sin^2 alpha
    <= 0, so sigma decreases strictly on (90, 180) deg.

    Parameters
    ----------
    alpha_deg : float or ndarray
        Firing angle, deg.
    """
    alpha_rad = np.radians(np.asarray(alpha_deg, dtype=float))
    return 2.0 * (np.pi - alpha_rad) + np.sin(2.0 * alpha_rad)


def _denominator(alpha_deg, x_l_pu: float, x_c_pu: float):
    """D(alpha) = X_C sigma(alpha) / pi - X_L, the denominator of eq. 5 (zero at resonance)."""
    return x_c_pu * conduction_function(alpha_deg) / np.pi - x_l_pu


def tcsc_reactance_pu(alpha_deg, x_l_pu: float = DEFAULT_X_L_PU, x_c_pu: float = DEFAULT_X_C_PU):
    """X_TCSC(alpha) = X_C X_L / (X_C sigma(alpha) / pi - X_L)   (eq. 5), vectorised over alpha.

    The capacitor -j X_C in parallel with the TCR j X_TCR = j pi X_L / sigma (eq. 3, 4):
    Z = (-j X_C)(j X_TCR) / (j (X_TCR - X_C)) = j X_C X_TCR / (X_C - X_TCR), which after
    multiplying through by sigma / pi is eq. 5. Negative values are capacitive (eq. 2).
    At a resonance angle the denominator vanishes and the value is +-inf.

    Parameters
    ----------
    alpha_deg : float or ndarray
        Firing angle in [90, 180] deg.
    x_l_pu, x_c_pu : float
        Reactor and capacitor reactances, pu (positive; default Lakdja's 0.3 and 0.1).

    Returns
    -------
    float or ndarray
        X_TCSC, pu (a float for a scalar angle).

    Raises
    ------
    ValueError
        X_L or X_C not a positive finite number.
    """
    _check_reactances(x_l_pu, x_c_pu)
    with np.errstate(divide="ignore"):
        x = x_c_pu * x_l_pu / _denominator(alpha_deg, x_l_pu, x_c_pu)
    return float(x) if np.ndim(x) == 0 else x


def tcsc_reactance_slope_pu_per_deg(alpha_deg, x_l_pu: float = DEFAULT_X_L_PU,
                                    x_c_pu: float = DEFAULT_X_C_PU):
    """d X_TCSC / d alpha in pu per degree, vectorised.

    With D = X_C sigma / pi - X_L and D' = -(4 X_C / pi) sin^2 alpha (per radian):
    dX/dalpha = -X_C X_L D' / D^2 = 4 X_C^2 X_L sin^2(alpha) / (pi D^2) >= 0,
    times pi/180 per degree. X_TCSC therefore increases with alpha on every interval free of
    resonance: the map alpha -> X is monotone inside a zone, which the placement uses.

    Parameters
    ----------
    alpha_deg : float or ndarray
        Firing angle, deg.
    x_l_pu, x_c_pu : float
        Reactor and capacitor reactances, pu (positive; default Lakdja's 0.3 and 0.1).
    """
    _check_reactances(x_l_pu, x_c_pu)
    alpha_rad = np.radians(np.asarray(alpha_deg, dtype=float))
    d = _denominator(alpha_deg, x_l_pu, x_c_pu)
    with np.errstate(divide="ignore"):
        slope_per_rad = 4.0 * x_c_pu ** 2 * x_l_pu * np.sin(alpha_rad) ** 2 / (np.pi * d * d)
    slope = slope_per_rad * np.pi / 180.0
    return float(slope) if np.ndim(slope) == 0 else slope


def firing_angle_deg(x_tcsc_pu: float, alpha_min_deg: float, alpha_max_deg: float,
                     x_l_pu: float = DEFAULT_X_L_PU, x_c_pu: float = DEFAULT_X_C_PU) -> float:
    """The alpha in [alpha_min, alpha_max] with X_TCSC(alpha) = x_tcsc_pu (inverse of eq. 5).

    Unique because X is strictly increasing on a resonance-free interval (Brent's method on
    X(alpha) - x_tcsc_pu, xtol 1e-12 deg).

    Parameters
    ----------
    x_tcsc_pu : float
        The reactance wanted, pu.
    alpha_min_deg, alpha_max_deg : float
        A resonance-free interval of firing angles, deg.
    x_l_pu, x_c_pu : float
        Reactor and capacitor reactances, pu (positive; default Lakdja's 0.3 and 0.1).

    Raises
    ------
    ValueError
        `x_tcsc_pu` outside [X(alpha_min), X(alpha_max)] (beyond 1e-14 pu).
    """
    x_lo = tcsc_reactance_pu(alpha_min_deg, x_l_pu, x_c_pu)
    x_hi = tcsc_reactance_pu(alpha_max_deg, x_l_pu, x_c_pu)
    if not x_lo <= x_tcsc_pu <= x_hi:
        if math.isclose(x_tcsc_pu, x_lo, rel_tol=0, abs_tol=1e-14):
            return float(alpha_min_deg)
        if math.isclose(x_tcsc_pu, x_hi, rel_tol=0, abs_tol=1e-14):
            return float(alpha_max_deg)
        raise ValueError(f"X_TCSC = {x_tcsc_pu} pu is outside [{x_lo}, {x_hi}] pu of the zone")
    if x_tcsc_pu == x_lo:
        return float(alpha_min_deg)
    if x_tcsc_pu == x_hi:
        return float(alpha_max_deg)
    return float(brentq(lambda a: tcsc_reactance_pu(a, x_l_pu, x_c_pu) - x_tcsc_pu,
                        alpha_min_deg, alpha_max_deg, xtol=1e-12, rtol=1e-14))


def resonance_angles_deg(x_l_pu: float = DEFAULT_X_L_PU, x_c_pu: float = DEFAULT_X_C_PU) -> np.ndarray:
    """Firing angles in [90, 180] deg where eq. 5 has a pole (X_C sigma(alpha) / pi = X_L).

    sigma falls strictly from pi (90 deg) to 0 (180 deg), so there is exactly one root when
    0 < pi X_L / X_C <= pi, i.e. X_L <= X_C, and none otherwise. With the paper's X_L = 0.3 pu
    and X_C = 0.1 pu (X_L / X_C = 3) eq. 5 has no resonance at all (docs/tcsc.md).

    Parameters
    ----------
    x_l_pu, x_c_pu : float
        Reactor and capacitor reactances, pu (positive; default Lakdja's 0.3 and 0.1).

    Returns
    -------
    ndarray
        The resonance angle(s), deg (empty when there is none).
    """
    _check_reactances(x_l_pu, x_c_pu)
    if x_l_pu > x_c_pu:
        return np.array([])
    if x_l_pu == x_c_pu:
        return np.array([ALPHA_FULL_CONDUCTION_DEG])
    root = brentq(lambda a: _denominator(a, x_l_pu, x_c_pu), ALPHA_FULL_CONDUCTION_DEG,
                  ALPHA_BLOCKED_DEG, xtol=1e-12)
    return np.array([root])


def standard_tcsc_reactance_pu(alpha_deg, x_l_pu: float = DEFAULT_X_L_PU,
                               x_c_pu: float = DEFAULT_X_C_PU):
    """The fundamental-frequency TCSC reactance that includes the capacitor-voltage transient
    (Fuerte-Esquivel, Acha, Ambriz-Perez, IEEE Trans. PWRS 15(1), 2000, eq. 2), for comparison.

    With beta = pi - alpha, k = sqrt(X_C / X_L), X_LC = X_C X_L / (X_C - X_L),
    C1 = (X_C + X_LC) / pi, C2 = 4 X_LC^2 / (X_L pi):
    X = -X_C + C1 (2 beta + sin 2 beta) - C2 cos^2(beta) (k tan(k beta) - tan(beta)).
    Poles where k beta = (2n - 1) pi / 2; for beta in [0, pi/2] only when k >= 1 (docs/tcsc.md).

    Parameters
    ----------
    alpha_deg : float or ndarray
        Firing angle, deg.
    x_l_pu, x_c_pu : float
        Reactor and capacitor reactances, pu (positive; default Lakdja's 0.3 and 0.1).

    Raises
    ------
    ValueError
        X_L = X_C (X_LC infinite), or a reactance not positive and finite.
    """
    _check_reactances(x_l_pu, x_c_pu)
    if x_l_pu == x_c_pu:
        raise ValueError("X_L = X_C: the standard formula's X_LC is infinite")
    beta = np.pi - np.radians(np.asarray(alpha_deg, dtype=float))
    k = math.sqrt(x_c_pu / x_l_pu)
    x_lc = x_c_pu * x_l_pu / (x_c_pu - x_l_pu)
    c1 = (x_c_pu + x_lc) / np.pi
    c2 = 4.0 * x_lc ** 2 / (x_l_pu * np.pi)
    # cos^2(beta) tan(beta) = sin(beta) cos(beta): finite at beta = pi/2.
    with np.errstate(divide="ignore", invalid="ignore"):
        bracket = np.cos(beta) ** 2 * k * np.tan(k * beta) - np.sin(beta) * np.cos(beta)
    x = -x_c_pu + c1 * (2.0 * beta + np.sin(2.0 * beta)) - c2 * bracket
    return float(x) if np.ndim(x) == 0 else x


def standard_resonance_angles_deg(x_l_pu: float = DEFAULT_X_L_PU,
                                  x_c_pu: float = DEFAULT_X_C_PU) -> np.ndarray:
    """Poles of the standard formula in [90, 180) deg: alpha_n = 180 - 90 (2n - 1) / k deg,
    k = sqrt(X_C / X_L) = omega_0 / omega (LC resonance over the network frequency), for every
    n >= 1 with (2n - 1) / k <= 1. None when k < 1, i.e. X_C < X_L, as in the paper."""
    _check_reactances(x_l_pu, x_c_pu)
    k = math.sqrt(x_c_pu / x_l_pu)
    angles = []
    n = 1
    while (2 * n - 1) / k <= 1.0:
        angles.append(180.0 - 90.0 * (2 * n - 1) / k)
        n += 1
    return np.array(angles)


def _check_reactances(x_l_pu: float, x_c_pu: float) -> None:
    if not (math.isfinite(x_l_pu) and x_l_pu > 0):
        raise ValueError(f"x_l_pu must be a positive finite number, got {x_l_pu!r}")
    if not (math.isfinite(x_c_pu) and x_c_pu > 0):
        raise ValueError(f"x_c_pu must be a positive finite number, got {x_c_pu!r}")


# --------------------------------------------------------------------------------------------
# 2. Operating zones
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class TcscZone:
    """A firing-angle range the device may use, with the paper's nominal angle in it.

    `name` is the paper's label (capacitive, inductive); what the range really gives is
    `reactance_sign`, computed from eq. 5 (docs/tcsc.md: with the paper's X_L and X_C both of
    its zones are capacitive).
    """
    name: str
    alpha_deg: float
    alpha_min_deg: float
    alpha_max_deg: float

    def reactance_range_pu(self, x_l_pu: float, x_c_pu: float) -> tuple[float, float]:
        """(X at alpha_min, X at alpha_max): the smallest and largest reactance in the zone."""
        return (tcsc_reactance_pu(self.alpha_min_deg, x_l_pu, x_c_pu),
                tcsc_reactance_pu(self.alpha_max_deg, x_l_pu, x_c_pu))

    def reactance_sign(self, x_l_pu: float, x_c_pu: float) -> str:
        x_lo, x_hi = self.reactance_range_pu(x_l_pu, x_c_pu)
        if x_hi < 0:
            return CAPACITIVE
        if x_lo > 0:
            return INDUCTIVE
        return "mixed"

    def resonance_distance_deg(self, x_l_pu: float, x_c_pu: float) -> float:
        """Smallest distance of the zone's ends from a resonance angle (inf when none exists);
        negative when a resonance lies inside the zone."""
        return resonance_distance_deg(self.alpha_min_deg, self.alpha_max_deg, x_l_pu, x_c_pu)


def resonance_distance_deg(alpha_min_deg: float, alpha_max_deg: float,
                           x_l_pu: float, x_c_pu: float) -> float:
    """Distance in degrees from [alpha_min, alpha_max] to the nearest resonance of eq. 5:
    +inf without resonance, negative (minus the distance to the nearer end) when inside."""
    distance = math.inf
    for r in resonance_angles_deg(x_l_pu, x_c_pu):
        if alpha_min_deg <= r <= alpha_max_deg:
            distance = min(distance, -min(r - alpha_min_deg, alpha_max_deg - r))
        else:
            distance = min(distance, alpha_min_deg - r if r < alpha_min_deg else r - alpha_max_deg)
    return float(distance)


def firing_angle_problem(alpha_deg: float, x_l_pu: float, x_c_pu: float) -> str | None:
    """Why a firing angle cannot be used, or None when it can.

    Refused: angles outside [90, 180] deg (the thyristors conduct symmetrically only there,
    eq. 3) and angles within `RESONANCE_TOLERANCE_DEG` of a resonance of eq. 5.

    Parameters
    ----------
    alpha_deg : float
        Firing angle, deg.
    x_l_pu, x_c_pu : float
        Reactor and capacitor reactances, pu.
    """
    if not ALPHA_FULL_CONDUCTION_DEG <= alpha_deg <= ALPHA_BLOCKED_DEG:
        return (f"firing angle {alpha_deg:g} deg is outside [{ALPHA_FULL_CONDUCTION_DEG:g}, "
                f"{ALPHA_BLOCKED_DEG:g}] deg, where the thyristors conduct symmetrically (eq. 3)")
    for alpha_r in resonance_angles_deg(x_l_pu, x_c_pu):
        if abs(alpha_deg - alpha_r) < RESONANCE_TOLERANCE_DEG:
            with np.errstate(divide="ignore"):
                x = tcsc_reactance_pu(alpha_deg, x_l_pu, x_c_pu)
            return (f"firing angle {alpha_deg:g} deg is within {RESONANCE_TOLERANCE_DEG:g} deg of the "
                    f"resonance of eq. 5 at {alpha_r:.4f} deg (X_L = {x_l_pu:g}, X_C = {x_c_pu:g} pu; "
                    f"X_TCSC = {x:+.4g} pu)")
    return None


def physical_zones(x_l_pu: float = DEFAULT_X_L_PU, x_c_pu: float = DEFAULT_X_C_PU) -> list[dict]:
    """The zones eq. 5 itself defines on [90, 180] deg: with a resonance alpha_r, inductive on
    [90, alpha_r) and capacitive on (alpha_r, 180]; without one, a single zone whose sign is
    the sign of X (capacitive when X_L > X_C). Each as {name, alpha_min_deg, alpha_max_deg,
    x_min_pu, x_max_pu} (open ends at a resonance carry +-inf reactances)."""
    resonances = resonance_angles_deg(x_l_pu, x_c_pu)
    if len(resonances) == 0 or resonances[0] <= ALPHA_FULL_CONDUCTION_DEG:
        x_lo = tcsc_reactance_pu(ALPHA_FULL_CONDUCTION_DEG, x_l_pu, x_c_pu)
        x_hi = tcsc_reactance_pu(ALPHA_BLOCKED_DEG, x_l_pu, x_c_pu)
        return [{"name": CAPACITIVE if x_hi < 0 else INDUCTIVE,
                 "alpha_min_deg": ALPHA_FULL_CONDUCTION_DEG, "alpha_max_deg": ALPHA_BLOCKED_DEG,
                 "x_min_pu": x_lo, "x_max_pu": x_hi}]
    alpha_r = float(resonances[0])
    return [
        {"name": INDUCTIVE, "alpha_min_deg": ALPHA_FULL_CONDUCTION_DEG, "alpha_max_deg": alpha_r,
         "x_min_pu": tcsc_reactance_pu(ALPHA_FULL_CONDUCTION_DEG, x_l_pu, x_c_pu), "x_max_pu": math.inf},
        {"name": CAPACITIVE, "alpha_min_deg": alpha_r, "alpha_max_deg": ALPHA_BLOCKED_DEG,
         "x_min_pu": -math.inf, "x_max_pu": tcsc_reactance_pu(ALPHA_BLOCKED_DEG, x_l_pu, x_c_pu)},
    ]


# The paper's two zones (section 5.2).
PAPER_ZONES = (
    TcscZone(CAPACITIVE, 148.0, 142.0, 180.0),
    TcscZone(INDUCTIVE, 125.0, 90.0, 129.0),
)
