"""Retargeting, mapping and filtering on synthetic hands whose true joint angles are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.hand import CAMERA_ANCHOR, ICUB_JOINTS, ICUB_LOWER, ICUB_UPPER, LEAP_ANCHOR, Anchor, RetargetConfig
from app.hand.filters import FilterConfig, OneEuroQuat, OneEuroVec, TrackingFilter
from app.hand.mapping import mirror_observation
from app.hand.observation import HandObservation
from app.hand.retarget import palm_frame_from_normal, retarget, synergy_fingers
from app.transforms import mat_from_quat, quat_from_axis_angle

J = {name: i for i, name in enumerate(ICUB_JOINTS)}
CFG = RetargetConfig()


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def synthetic_right_hand(flex: dict[int, tuple[float, float, float]] | None = None) -> np.ndarray:
    """21 keypoints of a right hand in its palm frame (x fingers, thumb +y, palm normal -z), metres.

    ``flex[f] = (mcp, pip, dip)`` flexion (rad, towards -z) of finger f (1 index .. 4 pinky).
    """
    flex = flex or {}
    kp = np.zeros((21, 3))
    kp[0] = [-0.09, 0.0, 0.0]
    ys = {1: 0.02, 2: 0.0, 3: -0.02, 4: -0.04}
    lengths = (0.045, 0.025, 0.02)
    for f in range(1, 5):
        base = 1 + 4 * f
        p = np.array([0.0, ys[f], 0.0])
        kp[base] = p
        angle = 0.0
        for j, (L, a) in enumerate(zip(lengths, flex.get(f, (0.0, 0.0, 0.0)), strict=True)):
            angle += a
            p = p + rot_y(angle) @ np.array([L, 0.0, 0.0])
            kp[base + 1 + j] = p
    # A straight thumb lying in the palm plane, pointing out sideways and forward.
    d = np.array([0.5, 1.0, 0.0]) / math.sqrt(1.25)
    kp[1] = [-0.06, 0.03, 0.0]
    for j in range(2, 5):
        kp[j] = kp[j - 1] + 0.03 * d
    return kp


def random_pose(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return mat_from_quat(q / np.linalg.norm(q)), rng.normal(scale=0.2, size=3)


def observe(kp_palm: np.ndarray, R: np.ndarray, t: np.ndarray, side: str = "right") -> HandObservation:
    kp = kp_palm @ R.T + t
    return HandObservation(side=side, p_palm=kp[[0, 5, 9, 13, 17]].mean(axis=0), keypoints=kp)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", range(5))
def test_flexion_angles_recovered_in_any_pose(seed: int) -> None:
    R, t = random_pose(seed)
    kp = synthetic_right_hand(
        {1: (0.6, 0.9, 0.0), 2: (1.2, 0.3, 0.0), 3: (0.2, 1.0, 0.0), 4: (0.4, 0.6, 0.0)}
    )
    out = retarget(observe(kp, R, t), "right", CFG)
    assert out is not None
    q = out.fingers
    assert q[J["index_proximal_joint"]] == pytest.approx(0.6, abs=1e-9)
    assert q[J["index_distal_joint"]] == pytest.approx(0.9, abs=1e-9)
    assert q[J["medium_proximal_joint"]] == pytest.approx(1.2, abs=1e-9)
    assert q[J["medium_distal_joint"]] == pytest.approx(0.3, abs=1e-9)
    assert q[J["pinky_proximal_joint"]] == pytest.approx(0.3, abs=1e-9)  # mean of ring and pinky
    assert q[J["pinky_distal_joint"]] == pytest.approx(0.8, abs=1e-9)
    np.testing.assert_allclose(out.R_world_palm, R, atol=1e-9)
    knuckles = kp[[5, 9, 13, 17]].mean(axis=0) @ R.T + t
    np.testing.assert_allclose(out.p_world_palm, knuckles - R @ np.array(CFG.knuckle_offset_palm), atol=1e-12)


def test_flat_hand_is_open_and_limits_clip() -> None:
    q = retarget(observe(synthetic_right_hand(), np.eye(3), np.zeros(3)), "right", CFG).fingers  # type: ignore[union-attr]
    for name in ("index", "medium", "pinky"):
        assert q[J[f"{name}_proximal_joint"]] == pytest.approx(0.0, abs=1e-9)
        assert q[J[f"{name}_distal_joint"]] == pytest.approx(0.0, abs=1e-9)
    assert q[J["thumb_proximal_joint"]] == pytest.approx(0.0, abs=1e-9)
    assert q[J["metacarpus_joint"]] == 0.0  # the thumb lies in the palm plane: not opposed
    extreme = synthetic_right_hand({1: (2.5, 2.5, 0.0), 2: (-0.5, -0.4, 0.0)})
    q = retarget(observe(extreme, np.eye(3), np.zeros(3)), "right", CFG).fingers  # type: ignore[union-attr]
    assert q[J["index_proximal_joint"]] == pytest.approx(ICUB_UPPER[J["index_proximal_joint"]])
    assert q[J["medium_proximal_joint"]] == 0.0 and q[J["medium_distal_joint"]] == 0.0  # hyperextension
    assert np.all(q >= ICUB_LOWER) and np.all(q <= ICUB_UPPER)


def test_thumb_opposition_rises_as_the_thumb_swings_under_the_palm() -> None:
    values = []
    for swing in (0.0, 0.5, 1.0, 1.5):
        kp = synthetic_right_hand()
        d = np.array([0.3, math.cos(swing), -math.sin(swing)])
        for j in range(2, 5):
            kp[j] = kp[j - 1] + 0.03 * d / np.linalg.norm(d)
        values.append(retarget(observe(kp, np.eye(3), np.zeros(3)), "right", CFG).fingers)  # type: ignore[union-attr]
    opp = [v[J["metacarpus_joint"]] for v in values]
    rot = [v[J["thumb_rotation_joint"]] for v in values]
    assert opp[0] == 0.0 and all(b > a for a, b in zip(opp, opp[1:], strict=False) if a < ICUB_UPPER[0])
    assert rot == pytest.approx([-CFG.thumb_rotation_coupling * o for o in opp])


def test_left_hand_gives_the_same_joints_and_the_mirrored_frame() -> None:
    R, t = random_pose(7)
    kp = synthetic_right_hand({1: (0.6, 0.9, 0.0), 3: (1.0, 1.0, 0.0)})
    m = np.diag([1.0, -1.0, 1.0])
    right = retarget(observe(kp, R, t), "right", CFG)
    left = retarget(observe(kp @ m, R, t, side="left"), "left", CFG)
    assert right is not None and left is not None
    np.testing.assert_allclose(left.fingers, right.fingers, atol=1e-6)
    # Both palm frames: x along the fingers, z = -normal; the left thumb is at -y.
    np.testing.assert_allclose(
        left.R_world_palm, R @ m @ m, atol=1e-9
    )  # same axes: the mirror is in the points
    # Mirroring the left observation across a world plane gives a right hand with the right joints.
    mirrored = mirror_observation(observe(kp @ m, R, t, side="left"), 0.0)
    assert mirrored.side == "right"
    again = retarget(mirrored, "right", CFG)
    assert again is not None
    np.testing.assert_allclose(again.fingers, right.fingers, atol=1e-6)


def test_fingertips_only_use_the_synergy() -> None:
    obs = HandObservation(
        side="right",
        p_palm=np.zeros(3),
        normal=np.array([0.0, 0.0, -1.0]),
        direction=np.array([1.0, 0.0, 0.0]),
        grab=0.5,
        pinch=0.0,
    )
    out = retarget(obs, "right", CFG)
    assert out is not None
    np.testing.assert_allclose(out.fingers, 0.5 * np.asarray(CFG.power_posture))
    np.testing.assert_allclose(out.R_world_palm, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(out.p_world_palm, [CFG.palm_to_knuckles_m - 0.011, 0.0, -0.004], atol=1e-12)
    sphere = HandObservation(
        side="right",
        p_palm=np.zeros(3),
        normal=np.array([0.0, 0.0, -1.0]),
        direction=np.array([1.0, 0.0, 0.0]),
        sphere_radius_m=0.04,
    )
    assert retarget(sphere, "right", CFG).grab == 1.0  # type: ignore[union-attr]
    q = synergy_fingers(1.0, 1.0, CFG)
    assert np.all(q >= ICUB_LOWER) and np.all(q <= ICUB_UPPER)
    assert palm_frame_from_normal(np.array([1.0, 0, 0]), np.array([1.0, 0, 0])) is None  # degenerate


def test_retarget_config_validates() -> None:
    with pytest.raises(ValueError, match="power_posture"):
        RetargetConfig(power_posture=(3.0,) * 11)
    with pytest.raises(ValueError, match="orientation"):
        RetargetConfig(orientation="sideways")  # type: ignore[arg-type]


# --- mapping ---------------------------------------------------------------------------------------


def test_leap_anchor_conventions() -> None:
    np.testing.assert_allclose(LEAP_ANCHOR.point(np.array([0.0, 0.2, 0.0])), [0.13, 0.0, 0.0])
    A = LEAP_ANCHOR.matrix
    np.testing.assert_allclose(A @ [1, 0, 0], [0, 1, 0])  # Leap x (user's right) -> world +y
    np.testing.assert_allclose(A @ [0, 1, 0], [0, 0, 1])  # Leap y (up) -> world +z
    np.testing.assert_allclose(A @ [0, 0, 1], [1, 0, 0])  # Leap z (towards the user) -> world +x
    assert LEAP_ANCHOR.proper and CAMERA_ANCHOR.proper
    # A palm shown to the camera (normal towards the camera, -z) faces the robot (world -x).
    np.testing.assert_allclose(CAMERA_ANCHOR.direction(np.array([0.0, 0.0, -1.0])), [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(CAMERA_ANCHOR.point(np.array([0.0, 0.0, 0.5])), [0.13, 0.0, 0.0])
    scaled = Anchor(scale=2.0)
    np.testing.assert_allclose(scaled.point(np.array([0.01, 0.2, 0.0])), [0.13, 0.02, 0.0])


def test_anchor_validates_and_mirrors() -> None:
    with pytest.raises(ValueError, match="orthogonal"):
        Anchor(axes=((1.0, 0.0, 0.0), (1.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
    with pytest.raises(ValueError, match="scale"):
        Anchor(scale=0.0)
    with pytest.raises(ValueError, match="p_world_rest"):
        Anchor(p_world_rest=(0.0, float("nan"), 0.0))
    mirror = Anchor(axes=((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)), p_device_rest=(0.0, 0.0, 0.0))
    assert not mirror.proper
    obs = HandObservation(side="left", p_palm=np.array([0.0, 0.1, 0.0]))
    assert mirror.observation(obs).side == "right"


# --- filters ---------------------------------------------------------------------------------------


def test_one_euro_smooths_jitter_and_follows_steps() -> None:
    rng = np.random.default_rng(1)
    f = OneEuroVec(FilterConfig().position)
    t = np.arange(300) / 60.0
    noisy = np.array([0.1, 0.0, 0.0]) + rng.normal(scale=0.002, size=(300, 3))
    out = np.array([f.filter(ti, x) for ti, x in zip(t, noisy, strict=True)])
    assert out[60:].std(axis=0).max() < 0.5 * noisy[60:].std(axis=0).min()  # 2 mm jitter at 60 Hz
    g = OneEuroVec(FilterConfig().position)
    step = np.array([g.filter(ti, np.array([0.0, 0.0, 0.1 if ti >= 1.0 else 0.0])) for ti in t])
    assert np.all(np.diff(step[:, 2]) >= -1e-12) and step[-1, 2] == pytest.approx(0.1, abs=1e-3)
    assert step[75, 2] > 0.05  # within 0.25 s of the step more than halfway there


def test_one_euro_orientation_stays_a_rotation() -> None:
    rng = np.random.default_rng(2)
    f = OneEuroQuat(FilterConfig().orientation)
    angles = []
    for k in range(200):
        noise = quat_from_axis_angle(rng.normal(size=3), 0.02)
        q = f.filter(k / 60.0, noise if k % 2 else -noise)  # q and -q: the same rotation
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12) and q[0] >= 0.0
        angles.append(2.0 * math.acos(min(1.0, q[0])))
    assert np.mean(angles[30:]) < 0.4 * 0.02  # jitter of 0.02 rad a frame is damped


def test_tracking_filter_hold_lost_jump_and_reset() -> None:
    from app.hand.retarget import Retargeted

    cfg = FilterConfig(hold_s=0.1, max_jump_m=0.3)
    tf = TrackingFilter(cfg, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))

    def m(x: float) -> Retargeted:
        return Retargeted(np.array([x, 0.0, 0.0]), np.eye(3), np.zeros(11), 0.0, 0.0, None)

    assert not tf.update(0.0, None).tracked  # nothing yet
    assert tf.update(0.02, m(0.1)).status == "reset"
    assert tf.update(0.04, m(0.1)).tracked
    held = tf.update(0.10, None)
    assert held.tracked and held.status == "held"
    assert tf.update(0.14, m(0.9)).status == "held"  # an implausible 0.8 m jump counts as a dropout
    lost = tf.update(0.20, None)
    assert not lost.tracked and lost.status == "lost"
    back = tf.update(0.22, m(0.5))
    assert back.tracked and back.status == "reset"
    np.testing.assert_allclose(back.p_world_palm, [0.5, 0.0, 0.0])  # starts where the hand is
