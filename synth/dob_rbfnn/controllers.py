"""The controllers of He et al., one per arm (decentralised), as digital controllers.

Errors (eq. 20-21), for arm i with joint reference x_d:

    z1 = x1 - x_d,   alpha1 = -K1 z1 + xdot_d,   z2 = x2 - alpha1,
    alpha1dot = -K1 (x2 - xdot_d) + xddot_d          (computable: no acceleration is measured).

RBFNN controller (eq. 45) with constant virtual inertia M_v (diagonal) and C_v = 0, so that
Mdot_v - 2 C_v = 0 is skew (the paper's requirement on the virtual part):

    tau = -z1 - K2 z2 - Dhat + C_v alpha1 + What' S(Z)                           (45)
    Whatdot_j = -Gamma (S_j(Z_j) z2_j + sigma What_j),  one network per joint j  (47)

Disturbance observer (eq. 25, 28, 50) for D = Sat(tau) - tau - f_dis, with Phi(z2) = k_d z2
(the disturbance gain K = k_d I):

    z3hatdot = -K M_v^{-1} (tau - C_v x2 + Dhat),   Dhat = z3hat + K z2           (50), (28)

Model-based controller (eq. 31) with its observer (eq. 27), on the nominal cooperative model
M_c = M_m + Q J_Phi' M_b J_Phi, C_c = C_m + Q J_Phi' C_b J_Phi + Q J_Phi' M_b Jdot_Phi
(C_b = 0 for a ball), G_c = G_m + Q J_Phi' G_b, and the measured internal force f_I.

PID (Table I), on e = x_d - x:  tau = K_P e + K_I int e + K_D edot.

All run at a fixed rate with zero-order hold; each integrates its own states by forward Euler
at that rate. Every law except the model-based one is diagonal joint by joint (K1, K2, M_v, K,
Gamma diagonal; one network per joint), so one object runs the joints of both arms at once on
arrays of 14 (the decentralised structure is in the gains, not in the loop). Torques are the commands *before* the saturation (eq. 5): the robot saturates them
and adds its own gravity compensation (`synth.dob_rbfnn.simulate`).

The network (docs/he-baxter.md, "the 7^3 nodes"): per joint j the input is
Z_j = (x1_j, x2_j, alpha1dot_j), three scalars, and the centres are a 7 x 7 x 7 lattice over
the box `Lattice.low`..`Lattice.high` of those inputs; the Gaussian (eq. 16) with the input
scaled so that neighbouring centres are one unit apart factorises into three 1-D Gaussians,
so S_j is the outer product of three 7-vectors: 7 x 343 numbers per arm from 7 x 3 x 7
exponentials, no loop over nodes.
"""
from __future__ import annotations

import dataclasses

import numpy as np

CENTRES_PER_INPUT = 7          # 7^3 nodes per joint network
N_INPUTS = 3                   # (x1_j, x2_j, alpha1dot_j)


def saturate(tau_n_m: np.ndarray, s_max_n_m: float) -> np.ndarray:
    """Sat of eq. 5: tau clipped to [-S_max, S_max] joint by joint."""
    return np.minimum(np.maximum(tau_n_m, -s_max_n_m), s_max_n_m)   # np.clip's result, without its wrapper


@dataclasses.dataclass(frozen=True)
class Lattice:
    """The centres of every joint's network: per joint and input, CENTRES_PER_INPUT points
    evenly from low to high; `width` is the Gaussian's zeta in units of the centre spacing."""
    low: np.ndarray              # (joints, 3)
    high: np.ndarray             # (joints, 3)
    width: float = 1.0

    @property
    def nodes(self) -> int:
        return CENTRES_PER_INPUT ** N_INPUTS

    def basis(self, z: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """S (joints x 343): S[j, (a, b, c)] = exp(-|u_j - (a, b, c)|^2 / width^2) with u_j the input
        of joint j scaled to centre-spacing units (eq. 16); written into `out` when given."""
        spacing = (self.high - self.low) / (CENTRES_PER_INPUT - 1)
        d = ((z - self.low) / spacing)[:, :, None] - np.arange(CENTRES_PER_INPUT, dtype=float)  # (joints, 3, 7)
        np.square(d, out=d)
        d *= -1.0 / self.width ** 2
        g = np.exp(d, out=d)
        n = z.shape[0]
        if out is None:
            out = np.empty((n, self.nodes))
        # the outer product g0 (x) (g1 (x) g2) with the long axis (49) innermost: node index
        # a * 49 + b * 7 + c, as the C-order flattening of (a, b, c)
        inner = (g[:, 1, :, None] * g[:, 2, None, :]).reshape(n, 1, -1)          # (joints, 1, 49)
        np.multiply(g[:, 0, :, None], inner, out=out.reshape(n, CENTRES_PER_INPUT, -1))
        return out

    def basis_norm_bound(self) -> float:
        """sup_Z |S_j(Z)|. |S_j|^2 factorises into three 1-D sums sum_c exp(-2 (u - c)^2 / width^2)
        over the 7 centres; each is at most the sum over all integers c, whose largest value is at
        an integer u (Poisson summation: a constant plus a positive cosine series in u), i.e.
        sum_k exp(-2 k^2 / width^2); the terms |k| > 6 (below exp(-72 / width^2)) are dropped."""
        k = np.arange(-(CENTRES_PER_INPUT - 1), CENTRES_PER_INPUT, dtype=float)
        return float(np.sqrt(np.sum(np.exp(-2.0 * k ** 2 / self.width ** 2)) ** N_INPUTS))


@dataclasses.dataclass(frozen=True)
class ArmGains:
    """Gains of the RBFNN and model-based controllers for a set of joints (one arm, or both
    stacked): K1, K2 (Table III), and the observer, network and virtual-inertia parameters of
    section IV."""
    k1: np.ndarray                # diagonal of K1
    k2: np.ndarray                # diagonal of K2
    disturbance_gain: float       # K = k_d I
    virtual_inertia: np.ndarray   # diagonal of M_v
    sigma: float
    gamma: float                  # Gamma = gamma I


@dataclasses.dataclass(frozen=True)
class PidGains:
    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray


def stacked(parts: list):
    """Gains (or lattices) of several joint sets as one: the fields concatenated."""
    first = parts[0]
    out = {}
    for f in dataclasses.fields(first):
        values = [getattr(p, f.name) for p in parts]
        if isinstance(values[0], np.ndarray):
            out[f.name] = np.concatenate(values)
        else:
            if any(v != values[0] for v in values):
                raise ValueError(f"{f.name} differs between the parts ({values}); it must be common")
            out[f.name] = values[0]
    return type(first)(**out)


def errors(q, qd, ref, k1):
    """z1, alpha1, z2, alpha1dot (eq. 20-21) from the measured state and the reference."""
    x_d, xdot_d, xddot_d = ref
    z1 = q - x_d
    alpha1 = -k1 * z1 + xdot_d
    z2 = qd - alpha1
    alpha1_dot = -k1 * (qd - xdot_d) + xddot_d
    return z1, alpha1, z2, alpha1_dot


class Rbfnn:
    """The RBFNN controller (45) with adaptive law (47) and, unless `observer=False`, the
    disturbance observer (50); one call per sample, for the joints of `gains`."""

    def __init__(self, gains: ArmGains, lattice: Lattice, dt_s: float, *, observer: bool = True):
        self.g, self.lattice, self.dt_s, self.observer = gains, lattice, dt_s, observer
        n = len(gains.k1)
        self.weights = np.zeros((n, lattice.nodes))      # What_j as rows
        self.z3_hat = np.zeros(n)
        self._kd_over_mv = gains.disturbance_gain / gains.virtual_inertia
        self._s = np.empty((n, lattice.nodes))           # work areas: no allocation per sample
        self._ds = np.empty((n, lattice.nodes))
        self._inputs = np.empty((n, N_INPUTS))
        self._leak = 1.0 - dt_s * gains.gamma * gains.sigma
        self.last = {}

    def __call__(self, q, qd, ref) -> np.ndarray:
        g = self.g
        z1, alpha1, z2, alpha1_dot = errors(q, qd, ref, g.k1)
        inputs = self._inputs                                           # Z_j = (x1_j, x2_j, alpha1dot_j)
        inputs[:, 0], inputs[:, 1], inputs[:, 2] = q, qd, alpha1_dot
        s = self.lattice.basis(inputs, out=self._s)
        network = np.einsum("jk,jk->j", self.weights, s)             # What_j' S_j
        d_hat = self.z3_hat + g.disturbance_gain * z2 if self.observer else 0.0 * z2   # (28)
        tau = -z1 - g.k2 * z2 - d_hat + network                        # (45), C_v = 0
        # the updates of the states for the next sample (forward Euler at the controller rate)
        # (47): What <- What - dt Gamma (S z2 + sigma What), in place
        np.multiply(s, (self.dt_s * g.gamma) * z2[:, None], out=self._ds)
        self.weights *= self._leak
        self.weights -= self._ds
        if self.observer:
            self.z3_hat -= self.dt_s * self._kd_over_mv * (tau + d_hat)                     # (50)
        self.last = {"d_hat": d_hat, "network": network, "z1": z1, "z2": z2}
        return tau


class ModelBased:
    """The model-based controller (31) with its observer (27)-(28) on the nominal cooperative
    model; `model(q, qd)` returns (M_c, C_c, G_c - G_comp, J_Phi') of this arm, `internal_force()`
    the measured f_I of this arm (the paper assumes it known)."""

    def __init__(self, gains: ArmGains, dt_s: float, cooperative_model, internal_force):
        self.g, self.dt_s = gains, dt_s
        self.model, self.internal_force = cooperative_model, internal_force
        self.z3_hat = np.zeros(len(gains.k1))
        self.last = {}

    def __call__(self, q, qd, ref) -> np.ndarray:
        g = self.g
        z1, alpha1, z2, alpha1_dot = errors(q, qd, ref, g.k1)
        m_c, c_c, g_res, j_phi_t = self.model(q, qd)
        jf = j_phi_t @ self.internal_force()
        d_hat = self.z3_hat + g.disturbance_gain * z2                                       # (28)
        tau = -z1 - g.k2 * z2 - jf - d_hat + g_res + c_c @ alpha1 + m_c @ alpha1_dot        # (31)
        rhs = tau + jf - c_c @ qd - g_res + d_hat
        self.z3_hat += self.dt_s * g.disturbance_gain * (-np.linalg.solve(m_c, rhs) + alpha1_dot)   # (27)
        self.last = {"d_hat": d_hat, "z1": z1, "z2": z2}
        return tau


class Pid:
    """PID on the joint error e = x_d - x (Table I's gains), integral by forward Euler."""

    def __init__(self, gains: PidGains, dt_s: float):
        self.g, self.dt_s = gains, dt_s
        self.integral = np.zeros(len(gains.kp))
        self.last = {}

    def __call__(self, q, qd, ref) -> np.ndarray:
        x_d, xdot_d, _ = ref
        e, edot = x_d - q, xdot_d - qd
        tau = self.g.kp * e + self.g.ki * self.integral + self.g.kd * edot
        self.integral += self.dt_s * e
        self.last = {"z1": -e}
        return tau
