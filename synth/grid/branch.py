"""The branch model, written once: the pi model of a line or transformer and its 2x2 admittance.

Branch k from bus f to bus t (MATPOWER's `makeYbus.m`) has the series admittance
y_s = 1 / (r + j x), the total line charging b (j b/2 at each end of the series element) and an
ideal transformer of complex ratio N = tap e^{j shift} on the FROM side, so that

    [I_f]   [ (y_s + j b/2) / |N|^2     -y_s / conj(N) ] [V_f]
    [I_t] = [ -y_s / N                   y_s + j b/2   ] [V_t]          (docs/powerflow.md, 2)

The matrix is linear in (y_s, b) together. Its change for a change dy_s of the series admittance
alone is therefore the same matrix with (dy_s, 0) in place of (y_s, b): `pi_admittance(dy_s, 0,
N)`. With dy_s/dx = -j y_s^2 (`series_admittance_slope`) that is dY/dx of the branch; with
dy_s = y_s' - y_s it is the exact update to a new reactance. Every user of the 2x2 matrix goes
through `pi_admittance`:

- Y_bus, Y_f, Y_t (`synth.grid.admittance.build_admittance`) and their update for one branch's
  new reactance (`with_branch_reactance`), dY_bus/dx_k (`dybus_dx`);
- dS/dx at the branch's two buses (`synth.grid.sensitivity.series_reactance_derivative`) and
  the from-end flow with its gradient (`branch_flow_gradient`);
- the powers a finite change adds at the two buses and their derivatives (`change_powers`): the
  4x4 change of the Newton Jacobian, for the screening's Woodbury steps and the first Newton
  step of a compensated power flow.

The series loss |V_f/N - V_t|^2 conj(y_s) (MATPOWER's `get_losses.m`) is `series_loss_pu`.
"""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class PiAdmittance:
    """The 2x2 admittance of one branch (complex scalars) or of many (arrays, one per branch).

    I_f = ff V_f + ft V_t and I_t = tf V_f + tt V_t, in pu.
    """
    ff: np.ndarray | complex
    ft: np.ndarray | complex
    tf: np.ndarray | complex
    tt: np.ndarray | complex

    def currents(self, v_from, v_to) -> tuple:
        """(I_f, I_t) injected into the branch at its two ends."""
        return self.ff * v_from + self.ft * v_to, self.tf * v_from + self.tt * v_to

    def powers(self, v_from, v_to) -> tuple:
        """(S_f, S_t) = (V_f conj(I_f), V_t conj(I_t)) into the branch at its two ends, pu."""
        i_from, i_to = self.currents(v_from, v_to)
        return v_from * np.conj(i_from), v_to * np.conj(i_to)


def series_admittance(r_pu, x_pu):
    """y_s = 1 / (r + j x), pu."""
    return 1.0 / (r_pu + 1j * x_pu)


def series_admittance_slope(ys):
    """dy_s/dx = d/dx (r + j x)^-1 = -j y_s^2 (pu of admittance per pu of reactance)."""
    return -1j * ys ** 2


def pi_admittance(ys, b_pu, ratio) -> PiAdmittance:
    """The branch matrix of the module docstring.

    Parameters
    ----------
    ys : complex or ndarray
        Series admittance y_s (or a change dy_s of it), pu.
    b_pu : float or ndarray
        Total line charging b (0 for a change of y_s alone), pu.
    ratio : complex or ndarray
        N = tap e^{j shift}, on the from side (1 for a line).

    Returns
    -------
    PiAdmittance
        ff = (y_s + j b/2)/|N|^2, ft = -y_s/conj(N), tf = -y_s/N, tt = y_s + j b/2.
    """
    tt = ys + 1j * b_pu / 2.0
    return PiAdmittance(ff=tt / (ratio * np.conj(ratio)), ft=-ys / np.conj(ratio), tf=-ys / ratio, tt=tt)


def change_powers(change: PiAdmittance, v_f, v_t):
    """The powers a branch change matrix adds at its two buses, and their derivatives.

    With the change `change` (`pi_admittance(dy_s, 0, N)`) the mismatch of bus f gains
    dS_f = V_f conj(ff V_f + ft V_t), that of bus t dS_t = V_t conj(tf V_f + tt V_t); both
    depend on (theta_f, |V_f|, theta_t, |V_t|) only, so the Newton Jacobian changes by the 4x4
    block of their derivatives (docs/tcsc.md, section 6b):

        d dS_f/d theta_f = j dS_f - j |V_f|^2 conj(ff),   d dS_f/d|V_f| = e_f conj(I_f) + |V_f| conj(ff),
        d dS_f/d theta_t = -j V_f conj(ft V_t),            d dS_f/d|V_t| = V_f conj(ft) conj(e_t),

    e = V/|V|, and likewise at t. Arrays of branches (or scalars) alike.

    Returns
    -------
    tuple
        (dS_f, dS_t, dS_f/d(theta_f, |V_f|, theta_t, |V_t|), dS_t/d(...)): the derivatives
        (m, 4) complex.
    """
    v_f, v_t = np.atleast_1d(v_f), np.atleast_1d(v_t)
    ff, ft, tf, tt = (np.atleast_1d(change.ff), np.atleast_1d(change.ft),
                      np.atleast_1d(change.tf), np.atleast_1d(change.tt))
    i_f = ff * v_f + ft * v_t
    i_t = tf * v_f + tt * v_t
    ds_f, ds_t = v_f * np.conj(i_f), v_t * np.conj(i_t)
    e_f, e_t = v_f / np.abs(v_f), v_t / np.abs(v_t)
    d_f = np.stack([1j * ds_f - 1j * np.abs(v_f) ** 2 * np.conj(ff),
                    e_f * np.conj(i_f) + np.abs(v_f) * np.conj(ff),
                    -1j * v_f * np.conj(ft * v_t),
                    v_f * np.conj(ft) * np.conj(e_t)], axis=1)
    d_t = np.stack([-1j * v_t * np.conj(tf * v_f),
                    v_t * np.conj(tf) * np.conj(e_f),
                    1j * ds_t - 1j * np.abs(v_t) ** 2 * np.conj(tt),
                    e_t * np.conj(i_t) + np.abs(v_t) * np.conj(tt)], axis=1)
    return ds_f, ds_t, d_f, d_t


def series_loss_pu(ys, ratio, v_from, v_to):
    """The complex series loss |V_f/N - V_t|^2 conj(y_s) of a branch, pu (`get_losses.m`):
    the current through the series element squared, times its impedance. The charging is no
    loss."""
    return np.abs(v_from / ratio - v_to) ** 2 * np.conj(ys)
