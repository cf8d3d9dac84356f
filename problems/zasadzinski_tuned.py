"""`zasadzinski-2dof-tuned`: the problem of `zasadzinski-2dof` (same arm bounds, domain D,
performance output v = [q~; q~dot; nu u] and nu = 0.4, so gamma means the same L2 gain from wbar to
v) designed by the weights search of `robot-reduced-order-ofb` instead of the paper's fixed
structure (Zasadzinski, Richard, Khelfi, Darouach, "Disturbance attenuation and trajectory tracking
via a reduced-order output feedback controller for robot manipulators", R1 = 0, eps = 0.0009).

The weights search moves the observer gain from phi (47b) into the free weight R1 of Lemma 1
(R1 -> R1 - a R2, phi = 0, eps = infinity >= eps_min) and picks mu, a and gamma: the least gamma
whose closed loop (15) has no mode faster than `TUNED_BANDWIDTH_RAD_S`. The paper-structure design
of `zasadzinski-2dof` has its fastest mode at about 800 rad/s (the observer); a bound of 150 rad/s
gives a certified gamma 2.6 % above the infimum nu / sqrt(1 - nu^2) of (44), against 10.7 % for the
paper's structure. docs/zasadzinski.md, "The weights search", has the trade-off curve this bound
was read from.
"""
from __future__ import annotations

from problems.robot2dof import zasadzinski_spec

TUNED_BANDWIDTH_RAD_S = 150.0


def tuned_spec() -> dict:
    """The spec of catalog entry `zasadzinski-2dof-tuned`.

    Returns
    -------
    dict
        The spec of `zasadzinski-2dof` with `search: "weights"` and the bandwidth bound.
    """
    spec = zasadzinski_spec()
    spec.update(search="weights", bandwidth_max_rad_s=TUNED_BANDWIDTH_RAD_S)
    return spec
