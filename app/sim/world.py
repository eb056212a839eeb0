"""The World owns one MuJoCo model and data: named state accessors, actuation, stepping.

Only the simulation loop calls into a World; UI threads never do (they enqueue commands).
Frames: world z up (MuJoCo's); poses are named frame-first (p_world_site, q_world_base, wxyz).
"""

from __future__ import annotations

from functools import cached_property

import mujoco
import numpy as np

from app.control.model import ARM_JOINTS, RobotState
from app.hand.frame import ICUB_JOINTS
from app.handover.participant import bar_in_reach
from app.sim import palette
from app.sim.scene import HAND_PALM_BODY, HAND_PREFIX, SceneConfig, build_model
from app.sim.visuals import SceneVisuals
from app.transforms import F64, quat_from_mat

SIGNAL_OFF = np.array(palette.SIGNAL_OFF)
SIGNAL_COLORS: dict[str, F64] = {
    "ready": np.array(palette.SIGNAL_READY),  # green: the robot is ready for the handover
    "failure": np.array(palette.SIGNAL_FAILURE),  # red: the transfer failed, try again
}
_BADQACC, _BADQPOS, _BADQVEL = (
    int(mujoco.mjtWarning.mjWARN_BADQACC),
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
)
GRIPPER_OPEN_RAD = 0.0
GRIPPER_CLOSED_RAD = 1.25


class World:
    """One simulated scene. ``t`` is simulation time in seconds."""

    def __init__(self, cfg: SceneConfig | None = None, model: mujoco.MjModel | None = None) -> None:
        cfg = cfg or SceneConfig()
        self.cfg = cfg
        self.m = model if model is not None else build_model(cfg)
        self.d = mujoco.MjData(self.m)
        m = self.m
        self.has_hand = cfg.hand_side is not None
        jnt = m.joint("astrobee_root")
        self._base_qadr = int(jnt.qposadr[0])
        self._base_vadr = int(jnt.dofadr[0])
        self._arm_qadr = np.array([m.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._arm_vadr = np.array([m.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._finger_qadr = int(m.joint("finger_left_joint").qposadr[0])
        self._finger_dof = int(m.joint("finger_left_joint").dofadr[0])
        # RobotState is a slice of qpos/qvel: the arm joints must follow the root joint directly
        if list(self._arm_qadr) != [self._base_qadr + 7, self._base_qadr + 8] or list(self._arm_vadr) != [
            self._base_vadr + 6,
            self._base_vadr + 7,
        ]:
            raise ValueError("scene: the arm joints must directly follow astrobee_root in the model")
        self.base_body = m.body("astrobee").id
        self.gripper_body = m.body("arm_distal").id
        self.grasp_site = m.site("grasp_site").id
        self.bar_body = m.body("bar").id
        bar_j = m.joint("bar_root")
        self._bar_qadr = int(bar_j.qposadr[0])
        self._bar_vadr = int(bar_j.dofadr[0])
        self._pad_geoms = (m.geom("finger_left_pad").id, m.geom("finger_right_pad").id)
        self.signal_geom = m.geom("signal_light").id
        self._act_base = np.array(
            [m.actuator(n).id for n in ("base_fx", "base_fy", "base_fz", "base_tx", "base_ty", "base_tz")]
        )
        self._act_arm = np.array([m.actuator(n).id for n in ("arm_proximal_motor", "arm_distal_motor")])
        self._act_gripper = m.actuator("gripper").id
        if list(self._act_base) != list(range(6)) or list(self._act_arm) != [6, 7]:
            raise ValueError("scene: the base and arm motors must be the first eight actuators")
        self._eq_arm_locks = np.array([m.equality("arm_proximal_lock").id, m.equality("arm_distal_lock").id])
        self._qfrc_ext = np.zeros(m.nv)
        self.f_ext_world = np.zeros(6)  # last external wrench applied at the grasp site (N, N m)
        if self.has_hand:
            self.hand_body = m.body(HAND_PALM_BODY).id
            self._hand_mocap = int(m.body_mocapid[m.body("hand_target").id])
            self._act_hand = np.array([m.actuator(HAND_PREFIX + j).id for j in ICUB_JOINTS])
            hj = m.joint(HAND_PREFIX + "root")
            self._hand_qadr = int(hj.qposadr[0])
            self._hand_vadr = int(hj.dofadr[0])
        self.signal: str | None = None
        # grasp assist (see update_grasps): which geoms belong to whom, for contact classification
        self._eq_grasp_robot = m.equality("grasp_robot").id
        self._bar_geom = m.geom("bar_collision").id
        self._pad_bodies = (m.body("finger_left").id, m.body("finger_right").id)
        body_owner = np.zeros(m.nbody, dtype=np.int8)  # 0 other, 1 robot finger L, 2 finger R, 3 hand
        body_owner[self._pad_bodies[0]] = 1
        body_owner[self._pad_bodies[1]] = 2
        if self.has_hand:
            self._eq_grasp_hand = m.equality("grasp_hand").id
            for b in range(m.nbody):
                if m.body(b).name.startswith(HAND_PREFIX):
                    body_owner[b] = 3
        self._geom_owner = body_owner[m.geom_bodyid]
        self.robot_holding = False
        self.hand_holding = False
        # views into MjData for what every control step reads or writes (MjData's arrays never move,
        # so these stay valid for the World's life; slicing MjData anew costs more than the writes)
        d = self.d
        a, b = self._base_qadr, self._base_vadr
        self._robot_view = RobotState(d.qpos[a : a + 9], d.qvel[b : b + 8])
        self._ctrl_base = d.ctrl[0:6]
        self._ctrl_arm = d.ctrl[6:8]
        self._qfrc_applied = d.qfrc_applied
        self._ctrl_hand: F64 | None = None
        if self.has_hand:
            lo = int(self._act_hand[0])
            contiguous = list(self._act_hand) == list(range(lo, lo + len(self._act_hand)))
            self._ctrl_hand = d.ctrl[lo : lo + len(self._act_hand)] if contiguous else None
            self._mocap_p = d.mocap_pos[self._hand_mocap]
            self._mocap_q = d.mocap_quat[self._hand_mocap]
        mujoco.mj_forward(self.m, self.d)

    def body_poses(self, bodies: np.ndarray) -> tuple[F64, F64]:
        """World poses of ``bodies`` at the current state, copied: positions (N, 3) m, orientations (N, 4)
        wxyz. Forward kinematics of the current qpos (and mocap) on a private MjData: the simulation's own
        ``xpos``/``xquat`` hold the poses from before the last step, and are left as they are."""
        kin = self._kinematics
        kin.qpos[:] = self.d.qpos
        kin.mocap_pos[:] = self.d.mocap_pos
        kin.mocap_quat[:] = self.d.mocap_quat
        mujoco.mj_kinematics(self.m, kin)
        return kin.xpos[bodies].copy(), kin.xquat[bodies].copy()

    @cached_property
    def _kinematics(self) -> mujoco.MjData:
        return mujoco.MjData(self.m)

    @cached_property
    def visuals(self) -> SceneVisuals:
        """What this World's model draws (built on first use, then shared): the geometry its rounds log,
        the ``plain`` look (the model's own geoms; the ISS module and Astrobee's meshes are the page's)."""
        return SceneVisuals.from_model(self.m, "plain")

    def reset(self) -> None:
        """Back to the model's initial state: time 0, constraints as authored, no grasp, light off."""
        mujoco.mj_resetData(self.m, self.d)
        self.robot_holding = False
        self.hand_holding = False
        self._qfrc_ext[:] = 0.0
        self.f_ext_world = np.zeros(6)
        self.set_signal(None)
        mujoco.mj_forward(self.m, self.d)

    # ---- time and stepping ---------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulation time (s)."""
        return float(self.d.time)

    @property
    def dt(self) -> float:
        """Physics step (s)."""
        return float(self.m.opt.timestep)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (one call into MuJoCo), with the current external force."""
        self._qfrc_applied[:] = self._qfrc_ext
        mujoco.mj_step(self.m, self.d, n)

    def forward(self) -> None:
        """Recompute positions and velocities derived quantities without stepping."""
        mujoco.mj_forward(self.m, self.d)

    @property
    def instabilities(self) -> int:
        """How often MuJoCo found the state diverged (bad accelerations, positions or velocities) and
        reset it: when this grows during a step, that step's result is not physics."""
        w = self.d.warning
        return int(w[_BADQACC].number + w[_BADQPOS].number + w[_BADQVEL].number)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, by name (empty when there were none)."""
        out = {}
        for i, w in enumerate(self.d.warning):
            if w.number:
                out[mujoco.mjtWarning(i).name] = int(w.number)
        return out

    # ---- robot --------------------------------------------------------------------------------------
    def robot_state(self) -> RobotState:
        """Base pose and velocity (MuJoCo's free-joint conventions) and arm joints, copied."""
        a, b = self._base_qadr, self._base_vadr
        return RobotState(self.d.qpos[a : a + 9].copy(), self.d.qvel[b : b + 8].copy())

    def robot_state_view(self) -> RobotState:
        """Like robot_state, but views into MjData (no copy): their values change with the next step."""
        return self._robot_view

    def set_robot_pose(self, p_world: F64, q_world: F64, q_arm: F64 | None = None) -> None:
        """Teleport the robot (at rest); for resets only."""
        a, b = self._base_qadr, self._base_vadr
        self.d.qpos[a : a + 3] = p_world
        self.d.qpos[a + 3 : a + 7] = q_world
        self.d.qvel[b : b + 6] = 0.0
        if q_arm is not None:
            self.d.qpos[self._arm_qadr] = q_arm
            self.d.qvel[self._arm_vadr] = 0.0
            for k, eq in enumerate(self._eq_arm_locks):
                self.m.eq_data[eq, 0] = q_arm[k]
        mujoco.mj_forward(self.m, self.d)

    def set_base_wrench(self, wrench_body: F64) -> None:
        """Body-frame force (N) and torque (N m) at the centre of mass, through the six base motors."""
        self.d.ctrl[self._act_base] = wrench_body

    def apply_control(self, tau: F64) -> None:
        """A controller's generalized force: body wrench (6,) then, if given, arm torques (N, N m)."""
        if tau.shape[0] == 6:
            self._ctrl_base[:] = tau
        else:
            self._ctrl_base[:] = tau[0:6]
            self._ctrl_arm[:] = tau[6:8]

    def set_arm_torque(self, tau_nm: F64) -> None:
        """Arm joint torques (N m); effective only while the arm is unlocked."""
        self.d.ctrl[self._act_arm] = tau_nm

    def set_arm_locked(self, locked: bool) -> None:
        """Paper mode locks the arm joints at their current angles (equality constraints)."""
        if locked:
            for k, eq in enumerate(self._eq_arm_locks):
                self.m.eq_data[eq, 0] = self.d.qpos[self._arm_qadr[k]]
        self.d.eq_active[self._eq_arm_locks] = 1 if locked else 0

    def set_gripper(self, target_rad: float) -> None:
        """Finger angle command (0 open .. 1.25 closed), a position servo with limited force."""
        self.d.ctrl[self._act_gripper] = min(max(float(target_rad), GRIPPER_OPEN_RAD), GRIPPER_CLOSED_RAD)

    @property
    def finger_angle(self) -> float:
        """Measured finger angle (rad), 0 fully open."""
        return float(self.d.qpos[self._finger_qadr])

    def set_finger_angle(self, rad: float) -> None:
        """Teleport the fingers to ``rad`` (at rest) and command it; for resets only."""
        self.d.qpos[self._finger_qadr] = rad
        self.d.qvel[self._finger_dof] = 0.0
        self.set_gripper(rad)

    @property
    def finger_speed(self) -> float:
        """Measured finger angular speed (rad/s)."""
        return float(self.d.qvel[self._finger_dof])

    def gripper_aperture(self) -> float:
        """Clear opening between the two finger pads (m): their signed distance, what a bar must pass."""
        g1, g2 = self._pad_geoms
        return float(mujoco.mj_geomDistance(self.m, self.d, g1, g2, 0.2, None))

    def site_pose(self, site: int | None = None) -> tuple[F64, F64]:
        """Position (m) and rotation matrix of a site (default the grasp site) in the world frame."""
        s = self.grasp_site if site is None else site
        return self.d.site_xpos[s].copy(), self.d.site_xmat[s].reshape(3, 3).copy()

    def site_velocity(self, site: int | None = None) -> F64:
        """[linear, angular] velocity (m/s, rad/s) of a site in the world frame."""
        s = self.grasp_site if site is None else site
        out = np.zeros(6)
        mujoco.mj_objectVelocity(self.m, self.d, mujoco.mjtObj.mjOBJ_SITE, s, out, 0)
        return np.concatenate([out[3:6], out[0:3]])

    def apply_grasp_force(self, force_world: F64, torque_world: F64 | None = None) -> None:
        """External force (N) at the grasp site, world frame, held until changed (the paper's f_ext)."""
        tq = np.zeros(3) if torque_world is None else np.asarray(torque_world, dtype=float)
        f = np.asarray(force_world, dtype=float)
        self.f_ext_world = np.concatenate([f, tq])
        self._qfrc_ext[:] = 0.0
        if np.any(f) or np.any(tq):
            mujoco.mj_applyFT(
                self.m, self.d, f, tq, self.d.site_xpos[self.grasp_site], self.gripper_body, self._qfrc_ext
            )

    # ---- contacts ------------------------------------------------------------------------------------
    def subtree_geoms(self, body: int) -> np.ndarray:
        """Boolean mask over geoms whose body lies in the tree rooted at ``body``'s root."""
        root = int(self.m.body_rootid[body])
        return np.asarray(self.m.body_rootid[self.m.geom_bodyid] == root)

    def contact_normal_force(self, geom_mask: np.ndarray) -> float:
        """Sum of the normal forces (N) of the active contacts that involve a geom with ``geom_mask`` True."""
        m, d = self.m, self.d
        n = int(d.ncon)
        if n == 0:
            return 0.0
        hits = np.flatnonzero(geom_mask[d.contact.geom1[:n]] | geom_mask[d.contact.geom2[:n]])
        total = 0.0
        f6 = np.zeros(6)
        for i in hits:
            mujoco.mj_contactForce(m, d, int(i), f6)
            total += abs(float(f6[0]))
        return total

    # ---- grasp assist ---------------------------------------------------------------------------------
    def bar_contacts(self, with_force: bool = True) -> tuple[bool, bool, int, float]:
        """Contacts with the bar now: (left pad, right pad, number of hand bodies, total normal force N;
        0 unless ``with_force``)."""
        d = self.d
        n = d.ncon
        if n == 0:
            return False, False, 0, 0.0
        geoms = d.contact.geom[:n]
        bar = self._bar_geom
        left = right = False
        hand_bodies: set[int] = set()
        force = 0.0
        f6 = np.zeros(6)
        for i in range(n):
            g1, g2 = int(geoms[i, 0]), int(geoms[i, 1])
            if g1 == bar:
                other = g2
            elif g2 == bar:
                other = g1
            else:
                continue
            owner = self._geom_owner[other]
            if owner == 1:
                left = True
            elif owner == 2:
                right = True
            elif owner == 3:
                hand_bodies.add(int(self.m.geom_bodyid[other]))
            else:
                continue
            if with_force:
                mujoco.mj_contactForce(self.m, d, i, f6)
                force += abs(float(f6[0]))
        return left, right, len(hand_bodies), force

    def update_grasps(self, gripper_closing: bool, hand_grab: float) -> None:
        """Grasp assist: weld the bar to a holder that really closed on it, release when it opens.

        The robot holds the bar once its gripper is commanded closed and both finger pads touch the bar;
        the hand once its grab strength is >= 0.5 and at least two of its links touch the bar, or one
        does with the bar's axis across the palm's grasp box (``app.handover.participant.bar_in_reach``:
        the fingers close around it; the finger that meets it first alone would push it away). Each weld
        is released as soon as its holder opens (gripper command open, grab < 0.35). Contacts stay
        real: the weld only removes slip, which friction alone cannot hold reliably with the soft,
        mesh-based iCub fingers.
        """
        d = self.d
        robot_may_engage = not self.robot_holding and gripper_closing
        hand_may_engage = self.has_hand and not self.hand_holding and hand_grab >= 0.5
        # the contact scan is only needed where a weld may engage (it costs ~10 us per contact)
        left = right = False
        n_hand = 0
        if robot_may_engage or hand_may_engage:
            left, right, n_hand, _ = self.bar_contacts(with_force=False)
        if self.robot_holding and not gripper_closing:
            self.robot_holding = False
            d.eq_active[self._eq_grasp_robot] = 0
        elif not self.robot_holding and gripper_closing and left and right:
            self._engage(self._eq_grasp_robot, self.gripper_body)
            self.robot_holding = True
        if self.has_hand:
            if self.hand_holding and hand_grab < 0.35:
                self.hand_holding = False
                d.eq_active[self._eq_grasp_hand] = 0
            elif (
                not self.hand_holding
                and hand_grab >= 0.5
                and (n_hand >= 2 or (n_hand == 1 and bar_in_reach(*self.hand_pose(), *self.bar_pose())))
            ):
                self._engage(self._eq_grasp_hand, self.hand_body)
                self.hand_holding = True

    def _engage(self, eq: int, holder_body: int) -> None:
        """Activate a weld holding the bar at its current pose relative to ``holder_body``."""
        d, m = self.d, self.m
        R1 = d.xmat[holder_body].reshape(3, 3)
        R2 = d.xmat[self.bar_body].reshape(3, 3)
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:6] = R1.T @ (d.xpos[self.bar_body] - d.xpos[holder_body])
        m.eq_data[eq, 6:10] = quat_from_mat(R1.T @ R2)
        m.eq_data[eq, 10] = 1.0
        d.eq_active[eq] = 1

    def release_grasps(self) -> None:
        """Let go of the bar on both sides (the welds of the grasp assist); for resets."""
        self.robot_holding = self.hand_holding = False
        self.d.eq_active[self._eq_grasp_robot] = 0
        if self.has_hand:
            self.d.eq_active[self._eq_grasp_hand] = 0

    def hold_bar_in_hand(self) -> None:
        """Start with the bar already held by the hand (human-to-robot rounds)."""
        self._engage(self._eq_grasp_hand, self.hand_body)
        self.hand_holding = True

    def hold_bar_in_gripper(self) -> None:
        """Start with the bar already held by the robot."""
        self._engage(self._eq_grasp_robot, self.gripper_body)
        self.robot_holding = True

    # ---- signal light -------------------------------------------------------------------------------
    def set_signal(self, kind: str | None) -> None:
        """Switch the flashlight: None (off) or one of SIGNAL_COLORS."""
        if kind is not None and kind not in SIGNAL_COLORS:
            raise ValueError(f"signal: unknown {kind!r}; choose one of {', '.join(SIGNAL_COLORS)} or None")
        self.signal = kind
        self.m.geom_rgba[self.signal_geom] = SIGNAL_OFF if kind is None else SIGNAL_COLORS[kind]

    # ---- bar ----------------------------------------------------------------------------------------
    def bar_pose(self) -> tuple[F64, F64]:
        """Bar centre position (m) and wxyz orientation in the world frame."""
        a = self._bar_qadr
        return self.d.qpos[a : a + 3].copy(), self.d.qpos[a + 3 : a + 7].copy()

    def bar_velocity(self) -> F64:
        """Bar linear velocity in the world frame (m/s)."""
        b = self._bar_vadr
        return self.d.qvel[b : b + 3].copy()

    def bar_angular_velocity(self) -> F64:
        """Bar angular velocity (rad/s), MuJoCo's free-joint convention (body frame)."""
        b = self._bar_vadr
        return self.d.qvel[b + 3 : b + 6].copy()

    def bar_state_view(self) -> tuple[F64, F64]:
        """Views (no copy, valid until the next step) of the bar's qpos [p m, q wxyz] (7) and its
        linear velocity (3, world, m/s): for hot loops that must not allocate."""
        a, b = self._bar_qadr, self._bar_vadr
        return self.d.qpos[a : a + 7], self.d.qvel[b : b + 3]

    def grasp_site_view(self) -> tuple[F64, F64]:
        """Views of the grasp site's world position (3, m) and rotation matrix (9, row-major)."""
        s = self.grasp_site
        return self.d.site_xpos[s], self.d.site_xmat[s]

    def grasp_site_velocity_into(self, out6: F64) -> None:
        """The grasp site's [angular, linear] world velocity (rad/s, m/s; MuJoCo's order) into ``out6``."""
        mujoco.mj_objectVelocity(self.m, self.d, mujoco.mjtObj.mjOBJ_SITE, self.grasp_site, out6, 0)

    def set_bar_pose(self, p_world: F64, q_world: F64) -> None:
        """Teleport the bar (at rest); for resets only."""
        a, b = self._bar_qadr, self._bar_vadr
        self.d.qpos[a : a + 3] = p_world
        self.d.qpos[a + 3 : a + 7] = q_world
        self.d.qvel[b : b + 6] = 0.0
        mujoco.mj_forward(self.m, self.d)

    # ---- hand ---------------------------------------------------------------------------------------
    def set_hand_target(self, p_world: F64, q_world: F64) -> None:
        """Pose the palm should follow (the soft weld pulls it there)."""
        self._mocap_p[:] = p_world
        self._mocap_q[:] = q_world

    def set_hand_fingers(self, q_rad: F64) -> None:
        """iCub finger joint targets (rad, ICUB_JOINTS order), clipped to the joint limits by MuJoCo."""
        if self._ctrl_hand is not None:
            self._ctrl_hand[:] = q_rad
        else:
            self.d.ctrl[self._act_hand] = q_rad

    def hand_finger_targets(self) -> F64:
        """The iCub finger joint targets now commanded (rad, ICUB_JOINTS order), copied."""
        return self.d.ctrl[self._act_hand].copy()

    def hand_pose(self) -> tuple[F64, F64]:
        """Palm position (m) and wxyz orientation in the world frame."""
        return self.d.xpos[self.hand_body].copy(), self.d.xquat[self.hand_body].copy()

    def hand_position_view(self) -> F64:
        """View (no copy; its values change with every step) of the palm's world position (3, m)."""
        return self.d.xpos[self.hand_body]

    def set_hand_pose(self, p_world: F64, q_world: F64) -> None:
        """Teleport the hand and its target (at rest); for resets only."""
        a, b = self._hand_qadr, self._hand_vadr
        self.d.qpos[a : a + 3] = p_world
        self.d.qpos[a + 3 : a + 7] = q_world
        self.d.qvel[b : b + 6] = 0.0
        self.set_hand_target(p_world, q_world)
        mujoco.mj_forward(self.m, self.d)
