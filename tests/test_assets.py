"""Every scene compiles and steps 1 s under noisy controls with zero MuJoCo warnings (Menagerie's test)."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from app.hand.frame import ICUB_JOINTS
from app.sim import scene
from app.sim.scene import ASSETS_DIR, AssetError, HandServo, SceneConfig, build_model, load_hand_spec
from app.sim.world import World


def step_noisy(m: mujoco.MjModel, seconds: float = 1.0, seed: int = 0) -> mujoco.MjData:
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    lo = np.where(m.actuator_ctrllimited, m.actuator_ctrlrange[:, 0], -0.2)
    hi = np.where(m.actuator_ctrllimited, m.actuator_ctrlrange[:, 1], 0.2)
    for _ in range(int(seconds / m.opt.timestep)):
        d.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(m, d)
    return d


def warnings_of(d: mujoco.MjData) -> dict[str, int]:
    return {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(d.warning) if w.number}


@pytest.mark.parametrize("name", ["astrobee.xml", "bar.xml"])
def test_standalone_assets_step_without_warnings(name: str) -> None:
    m = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / name))
    d = step_noisy(m)
    assert warnings_of(d) == {}
    assert np.all(np.isfinite(d.qpos))


@pytest.mark.parametrize("side", ["right", "left", None])
def test_scene_steps_without_warnings(side: str | None) -> None:
    m = build_model(SceneConfig(hand_side=side))
    assert m.opt.gravity.tolist() == [0.0, 0.0, 0.0]
    d = step_noisy(m)
    assert warnings_of(d) == {}
    assert np.all(np.isfinite(d.qpos))


def test_robot_facts() -> None:
    m = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / "astrobee.xml"))
    body = m.body("astrobee")
    assert body.mass[0] == pytest.approx(9.58)
    assert np.allclose(body.inertia, [0.153, 0.143, 0.162])
    assert np.allclose(np.degrees(m.joint("arm_proximal_joint").range), [-120, 90], atol=0.01)
    assert np.allclose(np.degrees(m.joint("arm_distal_joint").range), [-90, 90], atol=0.01)
    assert np.allclose(m.geom("body").size * 2, [0.2905, 0.1519, 0.2811])
    assert np.allclose(m.geom("pm_left").size * 2, [0.3192, 0.0840, 0.3196])
    assert np.allclose(m.geom("finger_left_phalanx").size[0] * 2, 0.05)
    # the arm link is 0.10 m: distal body 0.1 m from the proximal joint
    assert np.allclose(m.body("arm_distal").pos, [0.1, 0, 0])


def test_gripper_opening_and_closing_on_the_bar() -> None:
    w = World(SceneConfig(hand_side=None))
    w.set_gripper(0.0)
    w.step(300)
    assert w.gripper_aperture() == pytest.approx(0.063, abs=0.003)  # fully open, as on the robot
    w.set_gripper(1.25)
    w.step(1500)
    assert w.gripper_aperture() < 0.012  # closed on nothing
    # now with the bar between the pads: the fingers stop on it, aperture = bar diameter
    w2 = World(SceneConfig(hand_side=None))
    p, R = w2.site_pose()
    w2.set_bar_pose(p, np.array([1.0, 0, 0, 0]))
    w2.set_gripper(1.25)
    w2.step(1500)
    assert w2.gripper_aperture() == pytest.approx(0.030, abs=0.003)


def test_icub_hand_has_11_joints_12_meshes_and_mirrors() -> None:
    for side in ("left", "right"):
        spec = load_hand_spec(side, HandServo())
        m = spec.compile()
        assert m.nmesh == 12
        names = [m.joint(i).name for i in range(m.njnt) if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
        assert sorted(names) == sorted(ICUB_JOINTS)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        thumb_y = d.xpos[m.body("thumb_fingertip_link").id][1] - d.xpos[m.body("palm_link").id][1]
        assert (thumb_y > 0) == (side == "right")  # thumb at +y for the right hand
        # flexing closes the fingers towards the palm side (-z) on both hands
        d.qpos[m.joint("index_proximal_joint").qposadr[0]] = 1.2
        mujoco.mj_forward(m, d)
        assert d.xpos[m.body("index_fingertip_link").id][2] < -0.01


def test_hand_follows_its_target() -> None:
    w = World(SceneConfig())
    target = np.array([0.2, 0.05, 0.1])
    w.set_hand_target(target, np.array([1.0, 0, 0, 0]))
    w.step(800)
    p, _ = w.hand_pose()
    assert np.linalg.norm(p - target) < 0.003


def test_malformed_asset_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "scene.xml"
    bad.write_text("<mujoco><worldbody><body name='x'><geom type='sphere' size='-1'/></body></worldbody>")
    with pytest.raises(AssetError, match=str(bad)):
        build_model(SceneConfig(hand_side=None), scene_xml=bad)


def _quat_mat(q: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, q)
    return out.reshape(3, 3)


@pytest.mark.parametrize("side", ["right", "left"])
def test_hand_collides_through_primitives_that_enclose_its_meshes(side: str) -> None:
    """Each iCub link: its STL mesh only for the eye, one capsule or box for contact, fitted to (and
    enclosing) that mesh's vertices; no mesh takes part in any contact pair."""
    m = build_model(SceneConfig(hand_side=side))
    hand_bodies = [b for b in range(m.nbody) if m.body(b).name.startswith("hand/")]
    assert len(hand_bodies) == 12
    paired = set(m.pair_geom1) | set(m.pair_geom2)
    capsules = 0
    for b in hand_bodies:
        geoms = range(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b])
        meshes = [g for g in geoms if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
        prims = [g for g in geoms if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH]
        assert len(meshes) == 1 and len(prims) == 1, m.body(b).name
        (mesh,), (prim,) = meshes, prims
        assert m.geom_contype[mesh] == m.geom_conaffinity[mesh] == 0 and m.geom_group[mesh] == 1
        assert mesh not in paired and prim in paired and m.geom_group[prim] == 3
        capsules += m.geom_type[prim] == mujoco.mjtGeom.mjGEOM_CAPSULE
        # the mesh's vertices, in the primitive's frame, all lie inside it
        a, n = m.mesh_vertadr[m.geom_dataid[mesh]], m.mesh_vertnum[m.geom_dataid[mesh]]
        v_body = m.mesh_vert[a : a + n] @ _quat_mat(m.geom_quat[mesh]).T + m.geom_pos[mesh]
        v = (v_body - m.geom_pos[prim]) @ _quat_mat(m.geom_quat[prim])
        size = m.geom_size[prim]
        if m.geom_type[prim] == mujoco.mjtGeom.mjGEOM_BOX:
            assert np.all(np.abs(v) <= size + 1e-9)
        else:
            z = np.clip(v[:, 2], -size[1], size[1])
            assert np.all(np.hypot(np.hypot(v[:, 0], v[:, 1]), v[:, 2] - z) <= size[0] + 1e-9)
            # a bounding capsule, not a loose one: some vertex touches its surface
            assert np.max(np.hypot(np.hypot(v[:, 0], v[:, 1]), v[:, 2] - z)) > size[0] - 1e-4
    assert capsules == 9  # every phalanx; the palm, the thumb's metacarpus and the index block are boxes


def test_the_committed_hand_fit_is_the_fit_of_the_installed_hand(tmp_path: Path) -> None:
    """app/sim/hand_collision.json (what every process reads instead of fitting) holds exactly what
    the fit gives now for the installed icub-models files, under their key; a stale key is not used."""
    assert scene._stored_fit(scene.hand_fit_key()) is not None, "run: python -m app.sim.scene"
    stored = scene._stored_fit(scene.hand_fit_key())
    fresh = scene.fit_hand_collision()
    assert stored is not None and stored.keys() == fresh.keys()
    for link, p in fresh.items():
        s = stored[link]
        assert s.kind == p.kind, link
        for a, b in ((s.pos, p.pos), (s.quat, p.quat), (s.size, p.size)):
            # JSON keeps every double; the tolerance is for another SciPy's optimizer (1 nm)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=link)
    assert scene._stored_fit("0" * 64) is None and scene._stored_fit("") is None


def test_contacts_are_explicit_pairs_with_the_bar_only() -> None:
    """Only the bar touches anything (robot, hand, enclosure), through explicit pairs that give the same
    contacts, with the same parameters, as the assets' contype/conaffinity bits would."""
    m = build_model(SceneConfig())
    bar = m.geom("bar_collision").id
    assert m.npair > 0 and all(bar in (m.pair_geom1[i], m.pair_geom2[i]) for i in range(m.npair))
    assert not np.any(m.geom_contype) and not np.any(m.geom_conaffinity)  # no broad phase

    def closed_on_the_bar(explicit: bool) -> list[tuple]:
        w = World(SceneConfig(explicit_pairs=explicit))
        p, _ = w.site_pose()
        w.set_bar_pose(p + np.array([0.0, 0.004, 0.0]), np.array([1.0, 0, 0, 0]))
        w.set_gripper(1.25)
        w.step(400)
        d = w.d
        return sorted(
            (
                tuple(sorted(w.m.geom(int(g)).name for g in d.contact.geom[i])),
                int(d.contact.dim[i]),
                tuple(np.round(d.contact.friction[i], 9)),
                tuple(np.round(d.contact.solref[i], 9)),
                tuple(np.round(d.contact.solimp[i], 9)),
            )
            for i in range(d.ncon)
        )

    pairs, masks = closed_on_the_bar(True), closed_on_the_bar(False)
    assert pairs == masks and len(pairs) >= 2
