"""Arm kinematics on Pinocchio: the paper's Puma 560 (Table 1) and m-joint serial arms (URDF
arms and the real arms of example-robot-data are built in bench.world.urdf).

The paper's kinematic map r = f(theta) (eq. 1) and its Jacobian J = df/dtheta (eq. 2) are
computed by Pinocchio only: `fk` is `pin.framesForwardKinematics`, `jacobian` the rows 0:3 of
`pin.computeFrameJacobian` in LOCAL_WORLD_ALIGNED axes (world axes, origin at the tool point),
so J theta_dot is the end-effector's linear velocity in world coordinates (eq. 2). For pose
tasks (n = 6) `jacobian6` keeps all six rows: J6 theta_dot = (v, omega), the tool's twist in
world axes at the tool point, and `pose` is the tool's placement (SE3).

The base placement is folded into the model (the placements of the joints and frames attached
to the universe are pre-multiplied by it), so Pinocchio's world frame is the task's world frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from bench.world.limits import joint_limited_bounds

#: Puma 560 standard DH rows (a [m], alpha [rad], d [m]) of the paper's Table 1; theta offsets 0.
#: Row 6's d = 0.3 m is the tool.
PUMA560_DH: tuple[tuple[float, float, float], ...] = (
    (0.0, np.pi / 2, 0.0),
    (0.43180, 0.0, 0.0),
    (0.02030, -np.pi / 2, 0.15005),
    (0.0, np.pi / 2, 0.43180),
    (0.0, -np.pi / 2, 0.0),
    (0.0, 0.0, 0.30000),
)

#: Puma 560 joint-angle limits in degrees, as in Corke's Robotics Toolbox model `mdl_puma560`
#: (which uses the same DH table): the usual published ranges of the Unimation arm.
PUMA560_LIMITS_DEG: tuple[tuple[float, float], ...] = (
    (-160.0, 160.0), (-45.0, 225.0), (-225.0, 45.0),
    (-110.0, 170.0), (-100.0, 100.0), (-266.0, 266.0),
)

#: Elbow-up nominal Puma pose (rad): upper arm raised 45 deg, forearm bent down, wrist bent.
#: It is the start of the IK (bench.scenarios.registry); q1 is turned towards the target there.
PUMA560_NOMINAL = (0.0, np.pi / 4, -np.pi / 2, 0.0, -np.pi / 4, 0.0)

TOOL_FRAME = "tool"


def _placement(base) -> pin.SE3:
    """A base given as pin.SE3, a 4x4 homogeneous matrix or a position (3,)."""
    if isinstance(base, pin.SE3):
        return pin.SE3(base)
    arr = np.asarray(base, dtype=float)
    if arr.shape == (3,) and np.all(np.isfinite(arr)):
        return pin.SE3(np.eye(3), arr)
    if arr.shape == (4, 4) and np.all(np.isfinite(arr)):
        return pin.SE3(arr)
    raise ValueError(
        f"base must be a finite position (3,), a 4x4 homogeneous matrix or a pin.SE3, "
        f"got shape {arr.shape}."
    )


def dh_placement(a: float, alpha: float, d: float) -> pin.SE3:
    """Standard DH: T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i); this is Tz(d) Tx(a) Rx(alpha),
    the next joint's placement in the frame of the joint that rotates by theta_i about its z."""
    c, s = np.cos(alpha), np.sin(alpha)
    rot = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return pin.SE3(rot, np.array([a, 0.0, d]))


class Arm:
    """One manipulator: a Pinocchio Model/Data pair, a base placement and an end-effector frame.

    Attributes:
        name: a label.
        model, data: the Pinocchio model (base folded in) and its workspace.
        base: the base placement in the world (pin.SE3).
        frame_id: the end-effector frame's index in `model.frames`.
        m: number of joints (nq = nv).
        lower_limits, upper_limits: joint-angle limits theta_minus, theta_plus (m,) (Remark 1).
        velocity_limits: joint-speed limits eta (m,), the model's (a URDF's `velocity`); inf
            where the model has none.
    """

    def __init__(self, model: pin.Model, tip_frame: str, base=(0.0, 0.0, 0.0),
                 name: str = "arm", nominal: Sequence[float] | None = None) -> None:
        if model.nq < 1:
            raise ValueError(f"an arm needs m >= 1 joints, the model has nq = {model.nq}.")
        if model.nq != model.nv:
            raise ValueError(
                f"only chains of 1-DoF joints (revolute, prismatic) are accepted; the model has "
                f"nq = {model.nq} != nv = {model.nv} (a continuous or free joint?)."
            )
        if not model.existFrame(tip_frame):
            raise ValueError(f"unknown end-effector frame {tip_frame!r}; the model has "
                             f"{some_frames(model)}.")
        self.name = str(name)
        self.base = _placement(base)
        self.model = pin.Model(model)
        self._fold_base(self.base)
        self.data = self.model.createData()
        self.frame_id = int(self.model.getFrameId(tip_frame))
        self.m = int(self.model.nq)
        self.lower_limits = np.array(self.model.lowerPositionLimit, dtype=float)
        self.upper_limits = np.array(self.model.upperPositionLimit, dtype=float)
        self.velocity_limits = np.array(self.model.velocityLimit, dtype=float)
        for arr in (self.lower_limits, self.upper_limits, self.velocity_limits):
            arr.setflags(write=False)
        nom = np.zeros(self.m) if nominal is None else np.array(nominal, dtype=float)
        self.nominal = self.check_q(nom)
        self.nominal.setflags(write=False)

    def _fold_base(self, base: pin.SE3) -> None:
        """Pre-multiply by the base whatever hangs on the universe (joints and frames)."""
        for j in range(1, self.model.njoints):
            if self.model.parents[j] == 0:
                self.model.jointPlacements[j] = base * self.model.jointPlacements[j]
        for f in self.model.frames:
            if f.parentJoint == 0 and f.name != "universe":
                f.placement = base * f.placement

    def check_q(self, q) -> np.ndarray:
        """q as a float array (m,), refusing other shapes and NaN/inf."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.m,):
            raise ValueError(f"q must have shape ({self.m},) for arm {self.name}, got {q.shape}.")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"q for arm {self.name} contains NaN or inf; give finite angles.")
        return q

    def fk(self, q) -> np.ndarray:
        """End-effector position f(theta) (eq. 1) in world coordinates, (3,)."""
        pin.framesForwardKinematics(self.model, self.data, self.check_q(q))
        return self.data.oMf[self.frame_id].translation.copy()

    def jacobian(self, q) -> np.ndarray:
        """Position Jacobian J(theta) (eq. 2), world-aligned axes, (3, m)."""
        J = pin.computeFrameJacobian(self.model, self.data, self.check_q(q), self.frame_id,
                                     pin.LOCAL_WORLD_ALIGNED)
        return J[:3]

    def fk_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """`fk(q)` and `jacobian(q)` from one kinematics pass."""
        J = pin.computeFrameJacobian(self.model, self.data, self.check_q(q), self.frame_id,
                                     pin.LOCAL_WORLD_ALIGNED)
        p = pin.updateFramePlacement(self.model, self.data, self.frame_id).translation.copy()
        return p, J[:3]

    def pose(self, q) -> pin.SE3:
        """End-effector placement in the world (rotation and position), a fresh pin.SE3."""
        pin.framesForwardKinematics(self.model, self.data, self.check_q(q))
        return pin.SE3(self.data.oMf[self.frame_id])

    def jacobian6(self, q) -> np.ndarray:
        """Pose Jacobian (6, m): rows 0:3 linear (= `jacobian`), rows 3:6 angular, world axes
        at the tool point, so J6 theta_dot = (v, omega) is the tool's twist in the world."""
        return pin.computeFrameJacobian(self.model, self.data, self.check_q(q), self.frame_id,
                                        pin.LOCAL_WORLD_ALIGNED).copy()

    def pose_jacobian6(self, q) -> tuple[pin.SE3, np.ndarray]:
        """`pose(q)` and `jacobian6(q)` from one kinematics pass."""
        J = self.jacobian6(q)
        return pin.SE3(pin.updateFramePlacement(self.model, self.data, self.frame_id)), J

    def task_jacobian(self, q, n: int) -> np.ndarray:
        """The Jacobian J_i of a task of dimension n (eq. 2): n = 3 position, n = 6 pose."""
        if n == 3:
            return self.jacobian(q)
        if n == 6:
            return self.jacobian6(q)
        raise ValueError(f"task dimension n must be 3 (position) or 6 (pose), got {n!r}.")

    def speed_bounds(self, q, c0: float = 1.0, eta=None) -> tuple[np.ndarray, np.ndarray]:
        """Remark 1: the joint-angle limits folded into the speed bounds of (5) at q,

            max(-eta, c0 (theta_minus - q)) <= theta_dot <= min(eta, c0 (theta_plus - q)),

        with eta the model's velocity limits (a URDF's `velocity`) unless given (scalar or (m,)).
        A joint outside its limits gets the speed that pulls it back (`joint_limited_bounds`).
        """
        q = self.check_q(q)
        eta = self.velocity_limits if eta is None else np.broadcast_to(
            np.asarray(eta, dtype=float), (self.m,))
        if not np.all(np.isfinite(eta) & (eta > 0)):
            raise ValueError(
                f"arm {self.name} needs positive finite joint-speed limits eta for Remark 1, got "
                f"{np.asarray(eta).tolist()}; pass eta= (rad/s) for a model without them."
            )
        return joint_limited_bounds(-eta, eta, q, self.lower_limits, self.upper_limits, c0)

    def joint_positions(self, q) -> np.ndarray:
        """World positions of the base, of every joint origin (in chain order) and of the tool
        point, (m + 2, 3): the arm's skeleton for figures."""
        pin.framesForwardKinematics(self.model, self.data, self.check_q(q))
        rows = [self.base.translation]
        rows += [self.data.oMi[j].translation for j in range(1, self.model.njoints)]
        rows.append(self.data.oMf[self.frame_id].translation)
        return np.array(rows, dtype=float)

    def __repr__(self) -> str:
        return f"Arm({self.name!r}, m={self.m}, base={self.base.translation.tolist()})"


def dh_arm(rows: Sequence[tuple[float, float, float]], limits: Sequence[tuple[float, float]],
           base=(0.0, 0.0, 0.0), name: str = "dh-arm",
           nominal: Sequence[float] | None = None) -> Arm:
    """An arm of revolute joints from standard DH rows (a, alpha, d) with theta offsets 0.

    Joint 1 sits at the base; joint i+1's placement in joint i's frame is Tz(d_i) Tx(a_i)
    Rx(alpha_i) and every joint turns about its local z; the tool frame follows the last row.
    """
    if len(rows) < 1:
        raise ValueError("an arm needs m >= 1 DH rows; got none.")
    if len(limits) != len(rows):
        raise ValueError(f"{len(limits)} joint limits given for {len(rows)} DH rows.")
    model = pin.Model()
    model.name = name
    parent, placement = 0, pin.SE3.Identity()
    for i, ((a, alpha, d), (lo, hi)) in enumerate(zip(rows, limits, strict=True)):
        if not lo < hi:
            raise ValueError(f"joint {i + 1} limits need lower < upper, got ({lo}, {hi}).")
        effort, speed = np.array([1e3]), np.array([np.inf])  # DH tables carry no speed limits
        parent = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}",
                                effort, speed, np.array([float(lo)]), np.array([float(hi)]))
        placement = dh_placement(a, alpha, d)
    model.addFrame(pin.Frame(TOOL_FRAME, parent, placement, pin.FrameType.OP_FRAME))
    return Arm(model, TOOL_FRAME, base=base, name=name, nominal=nominal)


def puma560(base=(0.0, 0.0, 0.0), name: str = "puma560") -> Arm:
    """The Puma 560 of the paper's Table 1 (standard DH, d6 = 0.3 m tool), m = 6.

    Joint limits: PUMA560_LIMITS_DEG (Corke's Robotics Toolbox, same DH convention).
    """
    limits = np.deg2rad(np.array(PUMA560_LIMITS_DEG))
    return dh_arm(PUMA560_DH, [tuple(r) for r in limits], base=base, name=name,
                  nominal=PUMA560_NOMINAL)


def serial_arm(m: int, base=(0.0, 0.0, 0.0), reach_m: float = 0.86,
               limit_rad: float = np.deg2rad(170.0), name: str | None = None) -> Arm:
    """A spatial chain of m revolute joints for sweeps over m (m >= 4 for redundancy in 3-D).

    Geometry (standard DH, theta offsets 0): every row has a = reach_m / m, d = 0 and
    alpha = +pi/2, -pi/2, +pi/2, ... (the last row alpha = 0), so joint 1 turns about the base's
    vertical z, each further axis is perpendicular to the one before, and axes i and i+2 are
    parallel at theta = 0. The links sum to reach_m (default 0.86 m = the Puma 560's upper arm
    plus forearm), so the reach is the same for every m. Limits are +-limit_rad per joint.
    Nominal pose: every joint at 0.4 rad, alternating sign, a bent pose away from the
    straight-arm singularity at theta = 0.
    """
    if not isinstance(m, (int, np.integer)) or m < 1:
        raise ValueError(f"m must be an integer >= 1 (>= 4 for a redundant 3-D arm), got {m!r}.")
    if not (np.isfinite(reach_m) and reach_m > 0):
        raise ValueError(f"reach_m must be a positive length in metres, got {reach_m}.")
    if not (0 < limit_rad <= np.pi):
        raise ValueError(f"limit_rad must lie in (0, pi], got {limit_rad}.")
    m = int(m)
    link = reach_m / m
    rows = [(link, (np.pi / 2 if i % 2 == 0 else -np.pi / 2) if i < m - 1 else 0.0, 0.0)
            for i in range(m)]
    nominal = 0.4 * np.where(np.arange(m) % 2 == 0, 1.0, -1.0)
    nominal[0] = 0.0
    return dh_arm(rows, [(-limit_rad, limit_rad)] * m, base=base,
                  name=name or f"serial{m}", nominal=nominal)


def some_frames(model: pin.Model, few: int = 8) -> str:
    """A few frame names of a model for an error message (links first)."""
    links = [f.name for f in model.frames if f.type == pin.FrameType.BODY] or \
        [f.name for f in model.frames]
    more = f" and {len(links) - few} more" if len(links) > few else ""
    return f"{len(model.frames)} frames, links such as {', '.join(links[:few])}{more}"


def require_joints(arm: Arm, n: int) -> Arm:
    """The arm, if it has at least n joints for a task of dimension n (J_i of eq. 2 is n x m)."""
    if arm.m < n:
        raise ValueError(f"arm {arm.name} has m = {arm.m} joints < n = {n}, the task dimension; "
                         f"choose a robot with at least {n} joints or a smaller task.")
    return arm


def pose_error(current: pin.SE3, target: pin.SE3) -> np.ndarray:
    """(p_target - p, log3(R_target R^T)) in world axes, (6,): the twist (LOCAL_WORLD_ALIGNED)
    that moves `current` onto `target` in unit time to first order."""
    rot = pin.log3(target.rotation @ current.rotation.T)
    return np.concatenate([target.translation - current.translation, rot])


def inverse_kinematics(arm: Arm, target, q_start=None, tol_m: float = 1e-9,
                       max_iter: int = 500, face_target: bool = False,
                       margin_rad: float = np.deg2rad(5.0)) -> np.ndarray:
    """Joint angles placing the end-effector at `target`, by damped least squares: a position
    (3,), or a pin.SE3 placement (pose task: e = `pose_error`, J = `jacobian6`, and tol_m bounds
    |e| in metres and radians together).

    Levenberg-Marquardt-damped Newton steps dq = J^T (J J^T + (|e|^2 + 1e-4) I)^{-1} e, each
    limited to 0.3 rad per joint and clipped into the joint limits shrunk by margin_rad and
    intersected with (-pi, pi] (so the answer is wrapped and strictly inside the limits),
    from q_start (default arm.nominal), until |fk(q) - target| <= tol_m. With face_target,
    joint 1 of the start is first turned by the target's azimuth in the base frame (for chains
    whose joint 1 turns about the base's z).

    Raises:
        ValueError: the target is not reached within max_iter steps (out of reach or blocked by
            the joint limits).
    """
    pose_task = isinstance(target, pin.SE3)
    if not pose_task:
        target = np.asarray(target, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f"target must be a finite position (3,) or a pin.SE3, "
                             f"got {target!r}.")
    lo = np.maximum(arm.lower_limits + margin_rad, np.nextafter(-np.pi, 0.0))  # open at -pi
    hi = np.minimum(arm.upper_limits - margin_rad, np.pi)
    if np.any(lo >= hi):
        raise ValueError(f"margin_rad = {margin_rad} leaves no room inside the joint limits.")
    q = np.array(arm.nominal if q_start is None else arm.check_q(q_start))
    if face_target:
        local = arm.base.actInv(target.translation if pose_task else target)
        q[0] += np.arctan2(local[1], local[0])
    q = np.clip(q, lo, hi)
    for _ in range(max_iter):
        if pose_task:
            M, J = arm.pose_jacobian6(q)
            e = pose_error(M, target)
        else:
            p, J = arm.fk_jacobian(q)
            e = target - p
        err = float(np.linalg.norm(e))
        if err <= tol_m:
            return q
        damp = err * err + 1e-4
        dq = J.T @ np.linalg.solve(J @ J.T + damp * np.eye(len(e)), e)
        dq *= min(1.0, 0.3 / max(float(np.max(np.abs(dq))), 1e-300))
        q = np.clip(q + dq, lo, hi)
    raise ValueError(
        f"inverse kinematics of {arm.name} did not reach {_describe(target)} within {max_iter} "
        f"steps (left {err:.2e}); the target is out of reach or blocked by joint limits."
    )


def _describe(target) -> str:
    if isinstance(target, pin.SE3):
        return f"the pose at {target.translation.round(4).tolist()}"
    return str(np.round(target, 4).tolist())
