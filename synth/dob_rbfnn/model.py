"""The cooperative system: two Baxter arms rigidly holding one ball (He et al., eq. 1-13).

Robot. Both 7-joint arms of Baxter from Rethink Robotics' `baxter_description` URDF (its
inertial parameters), shipped in `data/` with its licence (`data/SOURCES.md`); the file is read
in one place, `baxter_urdf_text`. The head pan and the gripper fingers are locked (the ball is
held with the fingers closed), so an arm is the 7 revolute joints S0, S1, E0, E1, W0, W1, W2 and
the dual-arm plant is their 14. Arm models come from the rigid-body layer
(`synth.rigid_body.Arm.from_urdf` on the URDF text with the other joints made fixed).

Object. A thin spherical shell (a small basketball) of mass m_b and radius r_b held between the
two gripper endpoints. Its centre-of-mass coordinates q_b = (p_b, orientation) with twist
(v_b, omega_b) in world axes give, for a sphere, constant world-frame inertia

    M_b = diag(m_b I3, (2/3) m_b r_b^2 I3),   C_b = 0 (omega x I omega = 0 for isotropic I),
    G_b = (0, 0, m_b g, 0, 0, 0)                                                    (eq. 6)

Rigid grasp (Assumptions 1-2). Each gripper frame is fixed to the ball: T_b = T_ee,i X_i with a
constant X_i (the grasp). Hence the ball's twist from either arm, with r_i = p_b - p_ee,i,

    [v_b; omega_b] = J_Phi,i(q_i) qd_i,   J_Phi,i = [[I, -[r_i]x], [0, I]] J_ee,i     (eq. 2)

and the closed chain is the constraint that both gripper frames move as one rigid body: their
spatial (world-frame) twists are equal, A(q) qd = (J^W_R - J^W_L) qd = 0, with the position
constraint T_L^{-1} T_R = T_LR constant.

Plant dynamics (exact, not the decentralised eq. 13). The ball is a payload of the left wrist
body (a rigid attachment is exactly that), and the right grasp is a 6-D closed-loop constraint
with multiplier lambda:

    [[M(q), A'], [A, 0]] [qdd; -lambda] = [tau - h(q, qd); -Adot qd]

lambda is the spatial wrench (world frame, at the world origin) the ball applies to the right
gripper. The left arm's wrench on the ball follows from the ball's Newton-Euler equation
(eq. 6-8); eq. 9-10 split each arm's wrench into the load share Q_i (M_b qdd_b + G_b) and the
internal force f_I,i, which sum to zero (eq. 7). `tests/test_he_baxter_model.py` checks the
split against an independent computation from the bare left arm's own joint equation.

This module adds to the rigid-body layer, on Pinocchio directly: the spatial frame Jacobian
and frame acceleration in WORLD axes (the layer returns LOCAL_WORLD_ALIGNED Jacobians and no
Jdot qd), and the constrained forward dynamics of the closed chain. They are written here so the
integrator can fold them into `synth.rigid_body`.
"""
from __future__ import annotations

import dataclasses
import hashlib
import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv as _dposv

from synth.rigid_body import Arm

DATA_DIR = Path(__file__).resolve().parent / "data"
BAXTER_URDF = DATA_DIR / "baxter.urdf"
BAXTER_URDF_SHA256 = "90f0d999242caadb1499dfb5f1f1b1525927a825cefe23f00f450860957ddc73"
SIDES = ("left", "right")
JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
GRIPPER_FRAME = {"left": "left_gripper", "right": "right_gripper"}
WRIST_JOINT = {"left": "left_w2", "right": "right_w2"}
GRAVITY_M_S2 = 9.81
POSITION_TOL = 1e-6         # |log6| of the grasp error above which restore() iterates


# --- the shipped URDF, read in one place ------------------------------------------------------------

@lru_cache(maxsize=1)
def baxter_urdf_text() -> str:
    """The shipped `baxter_description` URDF, checked against its recorded sha256."""
    raw = BAXTER_URDF.read_bytes()
    digest = hashlib.sha256(raw).hexdigest()
    if digest != BAXTER_URDF_SHA256:
        raise RuntimeError(f"{BAXTER_URDF} has sha256 {digest}, expected {BAXTER_URDF_SHA256}")
    return raw.decode("utf-8")


def joint_names(side: str) -> list[str]:
    return [f"{side}_{j}" for j in JOINTS]


def _urdf_moving(sides: tuple[str, ...]) -> str:
    """The URDF reduced to the arms of `sides`: the links of each `<side>_arm_mount` subtree and
    their ancestors (base, torso) are kept, everything else (head, sonar, the other arm) is
    dropped: it is fixed to the torso, so it changes no joint's dynamics. Every joint but the
    7 arm joints of `sides` is made fixed (the gripper fingers closed on the ball)."""
    root = ET.fromstring(baxter_urdf_text())
    joints = root.findall("joint")
    children = {}
    parent_of = {}
    for joint in joints:
        parent, child = joint.find("parent").get("link"), joint.find("child").get("link")
        children.setdefault(parent, []).append(child)
        parent_of[child] = parent
    keep = set()
    for side in sides:
        stack = [f"{side}_arm_mount"]
        while stack:
            link = stack.pop()
            keep.add(link)
            stack.extend(children.get(link, []))
        link = f"{side}_arm_mount"
        while link in parent_of:
            link = parent_of[link]
            keep.add(link)
    for element in list(root):
        if element.tag == "link" and element.get("name") not in keep:
            root.remove(element)
        elif element.tag == "joint" and element.find("child").get("link") not in keep:
            root.remove(element)
        elif element.tag == "gazebo" and element.get("reference") not in keep:
            root.remove(element)
    moving = {name for side in sides for name in joint_names(side)}
    for joint in root.findall("joint"):
        if joint.get("type") != "fixed" and joint.get("name") not in moving:
            joint.set("type", "fixed")
    return ET.tostring(root, encoding="unicode")


@lru_cache(maxsize=4)
def _arm_cached(sides: tuple[str, ...]) -> Arm:
    return Arm.from_urdf(_urdf_moving(sides), name="baxter_" + "_".join(sides))


def arm(side: str) -> Arm:
    """One Baxter arm (7 joints S0..W2) from the rigid-body layer; a fresh copy per call."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, got {side!r}")
    a = _arm_cached((side,))
    if a.joint_names != joint_names(side):
        raise RuntimeError(f"unexpected joint order {a.joint_names}")
    return a.copy()


def dual_arm() -> Arm:
    """Both arms, 14 joints: left S0..W2 then right S0..W2."""
    a = _arm_cached(SIDES)
    if a.joint_names != joint_names("left") + joint_names("right"):
        raise RuntimeError(f"unexpected joint order {a.joint_names}")
    return a.copy()


# --- the ball -----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Ball:
    """A thin spherical shell: mass, radius; inertia (2/3) m r^2 about every axis through the centre."""
    mass_kg: float
    radius_m: float

    @property
    def inertia_kg_m2(self) -> float:
        return 2.0 / 3.0 * self.mass_kg * self.radius_m ** 2

    def mass_matrix(self) -> np.ndarray:
        """M_b of eq. 6 in world axes at the centre (constant for a sphere)."""
        return np.diag([self.mass_kg] * 3 + [self.inertia_kg_m2] * 3)

    def gravity_wrench(self) -> np.ndarray:
        """G_b of eq. 6: the wrench that holds the ball still, (0, 0, m g, 0, 0, 0)."""
        return np.array([0.0, 0.0, self.mass_kg * GRAVITY_M_S2, 0.0, 0.0, 0.0])


def skew(r: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def point_twist_map(r_m: np.ndarray) -> np.ndarray:
    """[[I, -[r]x], [0, I]]: the twist of the point p + r from the twist (v_p, omega) at p."""
    out = np.eye(6)
    out[:3, 3:] = -skew(r_m)
    return out


# --- spatial kinematics on Pinocchio (what the layer does not offer) ----------------------------------

def spatial_jacobian(model: pin.Model, data: pin.Data, frame_id: int) -> np.ndarray:
    """The 6 x n WORLD-frame (spatial) Jacobian of a frame; `pin.computeJointJacobians` must have run."""
    return pin.getFrameJacobian(model, data, frame_id, pin.ReferenceFrame.WORLD)


def relative_pose_error(t_left: pin.SE3, t_right: pin.SE3, t_rel: pin.SE3) -> np.ndarray:
    """log6 of (T_L T_LR)^{-1} T_R: zero exactly when the grasp holds (6-vector, in the right frame)."""
    return pin.log6((t_left * t_rel).actInv(t_right)).vector


def _spd_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^{-1} b for a small symmetric positive definite a (LAPACK dposv: a tenth of the cost of
    numpy.linalg.solve's overhead at 6 x 6)."""
    _, x, info = _dposv(a, b)
    if info != 0:
        raise np.linalg.LinAlgError(f"dposv failed (info {info}): the grasp constraint is singular")
    return x


# --- the closed-chain plant ----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ContactWrenches:
    """The ball's wrenches on the arms at one instant, in the paper's convention (world axes,
    moments about the ball's centre; index 0 left, 1 right):

    on_arm[i]   = F_be,i, the counterforce the ball exerts on end effector i (eq. 7),
    external[i] = f_E,i = -Q_i (M_b qdd_b + G_b)                              (eq. 9),
    internal[i] = f_I,i = F_be,i - f_E,i, with f_I,left + f_I,right = 0         (eq. 7).
    """
    on_arm: tuple[np.ndarray, np.ndarray]
    external: tuple[np.ndarray, np.ndarray]
    internal: tuple[np.ndarray, np.ndarray]
    ball_wrench_required: np.ndarray   # M_b qdd_b + G_b (eq. 6, C_b = 0): what the arms supply together


class ClosedChain:
    """Two Baxter arms holding a ball rigidly: constrained forward dynamics (module docstring).

    `plant_arm` is the 14-joint dual arm (possibly a mismatched variant of `dual_arm()`); the
    ball is attached to its left wrist body at the pose the grasp `q0` gives, and the right
    grasp constraint T_L^{-1} T_R = T_LR is taken from `q0`, so q0 satisfies it exactly."""

    def __init__(self, plant_arm: Arm, ball: Ball, q0: np.ndarray, ball_centre_m: np.ndarray,
                 load_share: tuple[float, float] = (0.5, 0.5)):
        self.ball = ball
        self.load_share = load_share
        base = plant_arm.model
        data0 = base.createData()
        pin.framesForwardKinematics(base, data0, np.asarray(q0, dtype=float))
        self._wrist_joint = base.getJointId(WRIST_JOINT["left"])
        t_wrist = data0.oMi[self._wrist_joint]
        centre_in_wrist = t_wrist.actInv(np.asarray(ball_centre_m, dtype=float))
        shell = np.eye(3) * ball.inertia_kg_m2
        self.arm = plant_arm.with_payload(7, ball.mass_kg, centre_in_wrist, shell, name="baxter_dual+ball")
        self.model, self.data = self.arm.model, self.arm.data
        self.n = self.model.nv
        self.left_id = self.model.getFrameId(GRIPPER_FRAME["left"])
        self.right_id = self.model.getFrameId(GRIPPER_FRAME["right"])
        # the ball's centre as a frame of the left wrist body
        self.ball_id = self.model.addFrame(pin.Frame("ball_centre", self._wrist_joint,
                                                     pin.SE3(np.eye(3), centre_in_wrist), pin.FrameType.OP_FRAME))
        self.data = self.arm.data = self.model.createData()
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q0, dtype=float))
        self.t_rel = self.data.oMf[self.left_id].actInv(self.data.oMf[self.right_id])
        # grasp offsets: the ball centre seen from each gripper frame (constant, Assumption 1)
        self.grasp = {side: self.data.oMf[fid].actInv(self.data.oMf[self.ball_id])
                      for side, fid in (("left", self.left_id), ("right", self.right_id))}
        self._zeros = np.zeros(self.n)
        # the right grasp as Pinocchio's 6-D closed-loop constraint: the right gripper frame,
        # attached to the right wrist joint and (at q0) to the left wrist joint
        right, left = self.model.frames[self.right_id], self.model.frames[self.left_id]
        on_left = self.data.oMi[left.parentJoint].actInv(self.data.oMf[self.right_id])
        constraint = pin.RigidConstraintModel(pin.ContactType.CONTACT_6D, self.model, right.parentJoint,
                                              right.placement, left.parentJoint, on_left, pin.ReferenceFrame.LOCAL)
        self._constraints = pin.StdVec_RigidConstraintModel()
        self._constraints.append(constraint)
        self._constraint_datas = pin.StdVec_RigidConstraintData()
        self._constraint_datas.append(constraint.createData())
        pin.initConstraintDynamics(self.model, self.data, self._constraints, self._constraint_datas)
        self._prox = pin.ProximalSettings(1e-12, 1e-12, 1)
        self.last_error_max = 0.0       # |phi| before the last restore (the drift of one step)
        self.corrections = 0            # repeated Gauss-Newton steps taken by restore()
        self._restore_rhs = np.empty((6, 2))   # the right-hand sides of restore(), reused

    # -- dynamics --------------------------------------------------------------------------------

    def _constraint_jacobian(self, q: np.ndarray) -> np.ndarray:
        """A(q) = J^W_R - J^W_L (6 x 14); runs `computeJointJacobians` at q."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)
        return spatial_jacobian(m, d, self.right_id) - spatial_jacobian(m, d, self.left_id)

    def kkt_accelerations(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(qdd, lambda) of the KKT system written out (the reference for `accelerations`): qdd_free
        from ABA, M^{-1} from Pinocchio, lambda from the 6 x 6 Schur complement A M^{-1} A',
        the drift Adot qd as the difference of the grippers' spatial accelerations at qdd = 0."""
        m, d = self.model, self.data
        q, qd, tau = (np.asarray(x, dtype=float) for x in (q, qd, tau))
        a = self._constraint_jacobian(q)
        minv = pin.computeMinverse(m, d, q)
        qdd_free = pin.aba(m, d, q, qd, tau)
        pin.forwardKinematics(m, d, q, qd, self._zeros)
        drift = (pin.getFrameAcceleration(m, d, self.right_id, pin.ReferenceFrame.WORLD).vector
                 - pin.getFrameAcceleration(m, d, self.left_id, pin.ReferenceFrame.WORLD).vector)
        x = minv @ a.T
        lam = _spd_solve(a @ x, -drift - a @ qdd_free)
        return qdd_free + x @ lam, lam

    def accelerations(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(qdd, lambda) at (q, qd) under joint torques tau, by Pinocchio's `constraintDynamics`
        (the same KKT system solved in C++; equal to `kkt_accelerations` to 1e-11 on a
        consistent state, tests/test_he_baxter_model.py). lambda in the module's convention:
        the ball's spatial wrench on the right gripper, world axes, moment about the world origin."""
        qdd = pin.constraintDynamics(self.model, self.data, q, qd, tau, self._constraints,
                                     self._constraint_datas, self._prox)
        return qdd, self._lambda_world()

    def _lambda_world(self) -> np.ndarray:
        # Pinocchio's contact force: the same wrench in the right gripper's frame, about its origin
        local = self.data.lambda_c
        t = self.data.oMf[self.right_id]
        f = t.rotation @ local[:3]
        return np.concatenate([f, t.rotation @ local[3:] + np.cross(t.translation, f)])

    def step(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt_s: float):
        """One semi-implicit Euler step (qd += dt qdd, q += dt qd) followed by the return to the
        constraint (`restore`); returns (q, qd, qdd) with qdd that of the step. The multiplier of
        the step is `step_lambda()` until the next call."""
        qdd = pin.constraintDynamics(self.model, self.data, q, qd, tau, self._constraints,
                                     self._constraint_datas, self._prox)
        self._lambda_local = self.data.lambda_c.copy()
        self._right_pose = self.data.oMf[self.right_id].copy()
        qd = qd + dt_s * qdd
        q = q + dt_s * qd
        q, qd = self.restore(q, qd)
        return q, qd, qdd

    def step_lambda(self) -> np.ndarray:
        """lambda (world convention) of the last `step`."""
        f = self._right_pose.rotation @ self._lambda_local[:3]
        return np.concatenate([f, self._right_pose.rotation @ self._lambda_local[3:]
                               + np.cross(self._right_pose.translation, f)])

    def restore(self, q: np.ndarray, qd: np.ndarray):
        """Back onto the constraint manifold after a step (least-squares corrections):

            q  <- q - A^+ Ad(T_R) phi(q),     qd <- qd - A^+ A qd,     A^+ = A' (A A')^{-1},

        a Gauss-Newton step on the grasp error phi (the log6 of the relative pose, a twist in
        the right gripper's frame; Ad(T_R) phi is that twist in world axes, as A qd is) and the
        projection of qd onto A(q) qd = 0. One step's drift is O(dt^2) (about 1e-8 here), and a
        Gauss-Newton step leaves O(|phi|^2); it is repeated (up to 4 times) while
        |phi| > POSITION_TOL, which happens only for a state far from the manifold."""
        m, d = self.model, self.data
        for _ in range(4):
            pin.computeJointJacobians(m, d, q)          # joint placements and Jacobians at q
            err = self._grasp_error_from_joints()
            if _ == 0:
                self.last_error_max = float(np.abs(err).max())
            elif np.abs(err).max() <= POSITION_TOL:
                break
            a = spatial_jacobian(m, d, self.right_id) - spatial_jacobian(m, d, self.left_id)
            rhs = self._restore_rhs                     # [Ad(T_R) phi, A qd]: a work area, no allocation
            np.matmul(d.oMf[self.right_id].action, err, out=rhs[:, 0])
            np.matmul(a, qd, out=rhs[:, 1])
            step = _spd_solve(a @ a.T, rhs)
            q = q - a.T @ step[:, 0]
            qd = qd - a.T @ step[:, 1]
            if self.last_error_max <= POSITION_TOL:
                break
            self.corrections += 1
        return q, qd

    def _grasp_error_from_joints(self) -> np.ndarray:
        """phi from the joint placements in data (only the two gripper frames are updated)."""
        m, d = self.model, self.data
        pin.updateFramePlacement(m, d, self.left_id)
        pin.updateFramePlacement(m, d, self.right_id)
        return relative_pose_error(d.oMf[self.left_id], d.oMf[self.right_id], self.t_rel)

    def constraint_error(self, q: np.ndarray) -> np.ndarray:
        """The 6-vector log6 of the grasp's relative-pose error at q (zero on the manifold)."""
        pin.forwardKinematics(self.model, self.data, q)
        return self._grasp_error_from_joints()

    def ball_centre(self) -> np.ndarray:
        """The ball's centre at the joint placements in data (those of the last restore)."""
        return pin.updateFramePlacement(self.model, self.data, self.ball_id).translation.copy()

    def velocity_constraint(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """A(q) qd: the relative spatial twist of the two grippers (zero when the grasp holds)."""
        pin.computeJointJacobians(self.model, self.data, q)
        return (spatial_jacobian(self.model, self.data, self.right_id)
                - spatial_jacobian(self.model, self.data, self.left_id)) @ qd

    # -- the ball and the forces on it ----------------------------------------------------------------

    def ball_pose(self, q: np.ndarray, side: str) -> np.ndarray:
        """The ball's 4x4 pose computed from one arm's gripper and its grasp offset."""
        pin.framesForwardKinematics(self.model, self.data, q)
        fid = self.left_id if side == "left" else self.right_id
        return (self.data.oMf[fid] * self.grasp[side]).homogeneous

    def ball_jacobian(self, q: np.ndarray, side: str) -> np.ndarray:
        """J_Phi,i (eq. 2), 6 x 14: the ball's (v_b, omega_b) from arm i's joint velocities (the
        columns of the other arm are zero)."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        fid = self.left_id if side == "left" else self.right_id
        j = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        r = d.oMf[self.ball_id].translation - d.oMf[fid].translation
        return point_twist_map(r) @ j

    def ball_acceleration(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """(a_b, omegadot_b): the classical acceleration of the ball's centre and its angular
        acceleration, world axes (from the left arm, to which the ball is attached)."""
        pin.forwardKinematics(self.model, self.data, q, qd, qdd)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameClassicalAcceleration(self.model, self.data, self.ball_id,
                                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).vector

    def wrenches(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, lam: np.ndarray) -> ContactWrenches:
        """The ball's wrenches on the arms and their split (eq. 7-10) at one instant."""
        acc = self.ball_acceleration(q, qd, qdd)
        required = self.ball.mass_matrix() @ acc + self.ball.gravity_wrench()     # eq. 6 with C_b = 0
        centre = self.data.oMf[self.ball_id].translation
        # lambda is the spatial force (at the world origin) the ball applies to the right arm:
        # moved to the centre, n_c = n_0 - c x f
        on_right = np.concatenate([lam[:3], lam[3:] - np.cross(centre, lam[:3])])
        on_left = -required - on_right          # eq. 6-7: -(F_be,L + F_be,R) = M_b qdd_b + G_b
        q_left, q_right = self.load_share
        external = (-q_left * required, -q_right * required)
        internal = (on_left - external[0], on_right - external[1])
        return ContactWrenches((on_left, on_right), external, internal, required)
