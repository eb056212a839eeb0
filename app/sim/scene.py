"""Scene assembly: scene.xml (Astrobee, bar, enclosure) plus the iCub hand from the icub-models package.

The hand comes from ``<prefix>/share/iCub/robots/left_hand_mk3/model.urdf``; a right hand is its mirror
image across the palm's x-z plane. It is attached as a free body whose palm follows the mocap body
``hand_target`` through a soft weld (so contacts with the bar stay stable), and its 11 finger joints get
position servos named ``hand/<joint>`` in ``ICUB_JOINTS`` order.

Palm frame (both sides): fingers along +x, the palm faces -z, the thumb is at +y (right) or -y (left).

Collision shapes are made for contact, the meshes for the eye: each link's STL stays as a visual-only
geom (group 1, contype = conaffinity = 0), and the link collides through one primitive fitted to that
mesh's vertices (app/sim/_collision.py): a bounding capsule along the principal axis for every phalanx,
a bounding box for the palm and for the two chunky palm-side blocks (the thumb's metacarpus and the
index finger's adduction link), where a box fits closer. Primitives are group 3 (collision only).
The gripper's pads are boxes already (astrobee.xml), where the robot's pads are.

Who touches whom: hand primitives contype=2 conaffinity=4, so they touch only the bar (no
self-contacts, no hand-robot contacts: the participant acts on the robot only through the bar, as in
the paper); the robot's and the enclosure's bits (astrobee.xml, scene.xml) likewise touch only the bar.
``_explicit_pairs`` then compiles these bits into explicit ``<pair>`` elements (the same contacts with
the same parameters, and no broad phase over the bodies).
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
import sysconfig
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np

from app import paths
from app.hand.frame import ICUB_JOINTS
from app.sim import _collision, palette
from app.sim._collision import Kind, Primitive, fit_box, fit_capsule

ASSETS_DIR = paths.ASSETS_DIR
SCENE_XML = ASSETS_DIR / "scene.xml"
ROBOT_XML = ASSETS_DIR / "astrobee.xml"

HAND_PREFIX = "hand/"
HAND_PALM_BODY = HAND_PREFIX + "palm_link"
# Placeholder inertias in the URDF are 0.01 kg m^2 for 10 g links; we replace them by those of a
# solid of the link's mass with this radius of gyration (m).
_HAND_GYRATION_RADIUS_M = {"palm_link": 0.03}
_FINGER_GYRATION_RADIUS_M = 0.008
# links that get a bounding box instead of a capsule: the palm, and the palm-side blocks whose box is
# about two thirds of their capsule's volume (the fit itself always comes from the mesh)
_BOX_LINKS = frozenset({"palm_link", "metacarpus_link", "index_proximal_link"})


class AssetError(RuntimeError):
    """An asset that cannot be found or compiled; the message names the file."""


@dataclass(frozen=True, slots=True)
class HandServo:
    """Position servo gains of the iCub finger joints (N m/rad, N m s/rad), their torque limit (N m) and
    the palm weld."""

    kp: float = 0.4
    kv: float = 0.004
    joint_damping: float = 0.002
    joint_armature: float = 1e-4
    weld_timeconst_s: float = 0.02
    weld_dampratio: float = 1.0
    # servo targets stay this far inside the joint limits (rad): a finger commanded to its limit would
    # rest on it, a limit constraint every step for each of the 11 joints
    limit_inset_rad: float = 0.01
    # the most a finger servo gives (N m; None: no limit): 0.1 N m is ~2 N at a 5 cm fingertip. Without
    # it a finger that met the bar first (the pinky, as people close a fist) pressed it with its full
    # position error (kp 0.4 N m/rad) and pushed the compliant robot's gripper past alpha before the hand
    # held the bar. The real webcam hand closing on the bar, headless, at 21 tracked-frame rates and
    # phases (5-30 frames/s; the browser test's round settings): compliant 5 of 21 delivered without the
    # limit, 21 of 21 with it; rigid 21 of 21 either way (README, Grasp mechanics)
    max_torque_nm: float | None = 0.1


@dataclass(frozen=True, slots=True)
class SceneConfig:
    """What to build: the hand's side (or no hand), the physics step (s) and how contacts are found.

    explicit_pairs: compile the assets' contype/conaffinity bits into explicit pairs (the same contacts,
    no broad phase); on by default, the bench measures it off.
    """

    hand_side: Literal["left", "right"] | None = "right"
    physics_dt_s: float = 0.001
    servo: HandServo = HandServo()
    explicit_pairs: bool = True

    def __post_init__(self) -> None:
        if self.hand_side not in ("left", "right", None):
            raise ValueError(f"hand_side: {self.hand_side!r} is not 'left', 'right' or None")
        if not 0.0 < self.physics_dt_s <= 0.005:
            raise ValueError(f"physics_dt_s: {self.physics_dt_s} s is outside (0, 0.005]")


def icub_share_dir() -> Path:
    """The folder the icub-models wheel installs (``<prefix>/share/iCub``)."""
    candidates = [Path(sys.prefix) / "share" / "iCub", Path(sysconfig.get_path("data")) / "share" / "iCub"]
    try:
        import icub_models

        candidates.append(Path(icub_models.get_models_path()).parent / "share" / "iCub")
    except Exception:  # noqa: BLE001 - the package layout varies between releases; paths above suffice
        pass
    for c in candidates:
        if (c / "robots" / "left_hand_mk3" / "model.urdf").is_file():
            return c
    raise AssetError(
        "icub-models is not installed: no share/iCub/robots/left_hand_mk3/model.urdf under "
        + ", ".join(str(c) for c in candidates)
    )


def _mirror_quat(q: np.ndarray) -> np.ndarray:
    """Quaternion of M R M with M = diag(1, -1, 1) (reflection across the x-z plane)."""
    w, x, y, z = q
    return np.array([w, -x, y, -z])


def _mirror_spec(spec: mujoco.MjSpec) -> None:
    """Reflect every body, joint, geom and mesh of ``spec`` across the x-z plane, in place."""
    m = np.array([1.0, -1.0, 1.0])
    for body in spec.bodies:
        if body.name == "world":
            continue
        body.pos = np.asarray(body.pos) * m
        body.quat = _mirror_quat(np.asarray(body.quat))
        body.ipos = np.asarray(body.ipos) * m
        body.iquat = _mirror_quat(np.asarray(body.iquat))
    for joint in spec.joints:
        ax = np.asarray(joint.axis)
        joint.axis = np.array([-ax[0], ax[1], -ax[2]])  # rotation axis maps to -M a
        joint.pos = np.asarray(joint.pos) * m
    for geom in spec.geoms:
        geom.pos = np.asarray(geom.pos) * m
        geom.quat = _mirror_quat(np.asarray(geom.quat))
    for mesh in spec.meshes:
        mesh.scale = np.asarray(mesh.scale) * m  # MuJoCo flips the face winding for a negative scale


@lru_cache(maxsize=4)
def _hand_urdf(side: str) -> str:
    root = icub_share_dir()
    path = root / "robots" / "left_hand_mk3" / "model.urdf"
    text = path.read_text(encoding="utf-8")
    text = text.replace("package://iCub/", str(root.resolve()) + "/")
    text = re.sub(r"<gazebo>.*?</gazebo>", "", text, flags=re.S)
    text = re.sub(
        r"(<robot[^>]*>)",
        r'\1<mujoco><compiler discardvisual="false" fusestatic="false" strippath="false"/></mujoco>',
        text,
        count=1,
    )
    return text


def _quat_mat(q: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, q)
    return out.reshape(3, 3)


#: The fit of the installed icub-models hand, committed (``python -m app.sim.scene`` writes it): a
#: process then reads 12 primitives instead of fitting them (~0.17 s of its first World); used only
#: while its key matches what the fit depends on (``hand_fit_key``).
HAND_COLLISION_FILE = Path(__file__).with_name("hand_collision.json")


def hand_fit_key() -> str:
    """sha256 of what the hand's fit depends on: the URDF and every file it names, the fitting code
    (app/sim/_collision.py), the box links and MuJoCo's version (it compiles the meshes); "" when a
    file cannot be read (the fit then runs, and names the file)."""
    try:
        root = icub_share_dir()
        urdf = (root / "robots" / "left_hand_mk3" / "model.urdf").read_bytes()
        h = hashlib.sha256(f"mujoco {mujoco.__version__}; boxes {sorted(_BOX_LINKS)}\n".encode())
        h.update(Path(_collision.__file__).read_bytes())
        h.update(urdf)
        for rel in sorted(set(re.findall(rb'package://iCub/([^"]+)', urdf))):
            h.update(rel)
            h.update((root / rel.decode()).read_bytes())
    except (OSError, AssetError):
        return ""
    return h.hexdigest()


def _stored_fit(key: str) -> dict[str, Primitive] | None:
    try:
        stored = json.loads(HAND_COLLISION_FILE.read_text(encoding="utf-8"))
        if not key or stored.get("key") != key:
            return None
        return {
            link: Primitive(p["kind"], np.array(p["pos"]), np.array(p["quat"]), np.array(p["size"]))
            for link, p in stored["primitives"].items()
        }
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def write_hand_fit(path: Path = HAND_COLLISION_FILE) -> dict[str, Primitive]:
    """Fit the hand now and write the fit with its key to ``path`` (floats as JSON keeps them: exact)."""
    fit = fit_hand_collision()
    rows = {
        link: {"kind": p.kind, "pos": p.pos.tolist(), "quat": p.quat.tolist(), "size": p.size.tolist()}
        for link, p in fit.items()
    }
    text = json.dumps({"key": hand_fit_key(), "primitives": rows}, indent=1)
    path.write_text(text + "\n", encoding="utf-8")
    return fit


@lru_cache(maxsize=1)
def hand_collision_primitives() -> dict[str, Primitive]:
    """One collision primitive per link of the left iCub hand (:func:`fit_hand_collision`): the
    committed fit (``HAND_COLLISION_FILE``) when its key matches the installed files, else fitted now."""
    return _stored_fit(hand_fit_key()) or fit_hand_collision()


def fit_hand_collision() -> dict[str, Primitive]:
    """One collision primitive per link of the left iCub hand, fitted to the vertices of the link's
    collision mesh in the link's frame (m): link name (without ``l_hand_``) -> primitive.

    The right hand mirrors them with the rest of the hand. Identical meshes (the three fingers share
    theirs) are fitted once.
    """
    try:
        spec = mujoco.MjSpec.from_string(_hand_urdf("left"))
        m = spec.compile()
    except ValueError as exc:
        raise AssetError(f"{icub_share_dir()}/robots/left_hand_mk3/model.urdf: {exc}") from None
    fits: dict[tuple[bytes, Kind], Primitive] = {}
    out: dict[str, Primitive] = {}
    for g in range(m.ngeom):
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or (
            m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0
        ):
            continue
        link = m.body(m.geom_bodyid[g]).name.replace("l_hand_", "")
        mesh = m.geom_dataid[g]
        a, n = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
        v_mesh = m.mesh_vert[a : a + n].astype(float)
        kind: Kind = "box" if link in _BOX_LINKS else "capsule"
        key = (v_mesh.tobytes(), kind)
        if key not in fits:  # fitted in the mesh's frame, then placed like the mesh geom
            fits[key] = fit_box(v_mesh) if kind == "box" else fit_capsule(v_mesh)
        local = fits[key]
        R = _quat_mat(m.geom_quat[g])
        qm = np.zeros(4)
        mujoco.mju_mulQuat(qm, m.geom_quat[g], local.quat)
        out[link] = Primitive(kind, m.geom_pos[g] + R @ local.pos, qm, local.size)
    return out


def load_hand_spec(side: Literal["left", "right"], servo: HandServo) -> mujoco.MjSpec:
    """The iCub hand as an MjSpec: names without the ``l_hand_`` prefix, a free palm, sane inertias."""
    try:
        spec = mujoco.MjSpec.from_string(_hand_urdf(side))
    except ValueError as exc:
        raise AssetError(f"{icub_share_dir()}/robots/left_hand_mk3/model.urdf: {exc}") from None
    for el in [*spec.bodies, *spec.joints, *spec.geoms]:
        if el.name:
            el.name = el.name.replace("l_hand_", "")
    for body in spec.bodies:
        if body.name == "world":
            continue
        r = _HAND_GYRATION_RADIUS_M.get(body.name, _FINGER_GYRATION_RADIUS_M)
        body.fullinertia = np.full(6, np.nan)  # use diag inertia instead of the URDF's full one
        body.inertia = np.full(3, body.mass * r * r)
        body.iquat = np.array([1.0, 0.0, 0.0, 0.0])
        body.explicitinertial = True
    for joint in spec.joints:
        joint.damping = np.array([servo.joint_damping, 0.0, 0.0])
        joint.armature = servo.joint_armature
    for geom in list(spec.geoms):
        if geom.contype == 0 and geom.conaffinity == 0:
            geom.group = 1  # visual
            geom.rgba = np.array(palette.SKIN if side == "right" else palette.SKIN_LEFT)
        else:
            spec.delete(geom)  # the URDF's collision meshes: replaced by the fitted primitives below
    for link, prim in hand_collision_primitives().items():
        spec.body(link).add_geom(
            name=f"{link}_collision",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE if prim.kind == "capsule" else mujoco.mjtGeom.mjGEOM_BOX,
            size=prim.size,
            pos=prim.pos,
            quat=prim.quat,
            group=3,
            contype=2,
            conaffinity=4,
            condim=4,
            friction=np.array([1.2, 0.02, 0.001]),
            solref=np.array([0.004, 1.0]),
            rgba=np.array([0.5, 0.5, 0.5, 0.0]),
            density=0.0,
        )
    if side == "right":
        _mirror_spec(spec)
    palm = spec.body("palm_link")
    palm.add_freejoint(name="root")
    return spec


def _explicit_pairs(spec: mujoco.MjSpec) -> None:
    """Turn the contype/conaffinity bits of the assets into explicit ``<pair>`` elements, then clear them.

    The bits stay the readable statement of who touches whom (the bar touches the robot, the hand and
    the enclosure; nothing else touches anything); the pairs give MuJoCo exactly those geom pairs, so
    no broad phase runs over the bodies. Each pair gets what MuJoCo's mixing of the two geoms would
    give (condim and friction: the larger; solref and solimp: the solmix-weighted mean; margin and gap:
    the larger).
    """
    geoms = [g for g in spec.geoms if g.contype or g.conaffinity]
    for i, g1 in enumerate(geoms):
        for g2 in geoms[i + 1 :]:
            if not (g1.contype & g2.conaffinity or g2.contype & g1.conaffinity):
                continue
            if not g1.name or not g2.name:
                raise AssetError(f"unnamed collision geom next to {g1.name or g2.name!r}: pairs need names")
            f = np.maximum(np.asarray(g1.friction), np.asarray(g2.friction))
            m1, m2 = getattr(g1, "solmix", 1.0), getattr(g2, "solmix", 1.0)  # MuJoCo 4.2 has no solmix
            mix = m1 / (m1 + m2) if m1 + m2 > 0 else 0.5
            spec.add_pair(
                name=f"{g1.name}:{g2.name}",
                geomname1=g1.name,
                geomname2=g2.name,
                condim=max(g1.condim, g2.condim),
                friction=np.array([f[0], f[0], f[1], f[2], f[2]]),
                solref=mix * np.asarray(g1.solref) + (1.0 - mix) * np.asarray(g2.solref),
                solimp=mix * np.asarray(g1.solimp) + (1.0 - mix) * np.asarray(g2.solimp),
                margin=max(g1.margin, g2.margin),
                gap=max(g1.gap, g2.gap),
            )
    for g in geoms:
        g.contype = g.conaffinity = 0


def build_spec(cfg: SceneConfig = SceneConfig(), scene_xml: Path = SCENE_XML) -> mujoco.MjSpec:
    """The full scene as an MjSpec (compile it with ``.compile()``)."""
    try:
        spec = mujoco.MjSpec.from_file(str(scene_xml))
    except ValueError as exc:
        raise AssetError(f"{scene_xml}: {exc}") from None
    spec.option.timestep = cfg.physics_dt_s
    # grasp assist of the robot (see World.update_grasps): off until the pads close on the bar
    grasp_robot = spec.add_equality(
        type=mujoco.mjtEq.mjEQ_WELD,
        name="grasp_robot",
        name1="arm_distal",
        name2="bar",
        objtype=mujoco.mjtObj.mjOBJ_BODY,
    )
    grasp_robot.active = False
    grasp_robot.solref = np.array([0.01, 1.0])
    if cfg.hand_side is not None:
        hand = load_hand_spec(cfg.hand_side, cfg.servo)
        frame = spec.worldbody.add_frame(pos=[0.35, 0.0, -0.1])
        spec.attach(hand, prefix=HAND_PREFIX, frame=frame)
        weld = spec.add_equality(
            type=mujoco.mjtEq.mjEQ_WELD,
            name="hand_follow",
            name1="hand_target",
            name2=HAND_PALM_BODY,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
        )
        weld.data = np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0], dtype=float)  # identity relpose
        weld.solref = np.array([cfg.servo.weld_timeconst_s, cfg.servo.weld_dampratio])
        grasp_hand = spec.add_equality(
            type=mujoco.mjtEq.mjEQ_WELD,
            name="grasp_hand",
            name1=HAND_PALM_BODY,
            name2="bar",
            objtype=mujoco.mjtObj.mjOBJ_BODY,
        )
        grasp_hand.active = False
        grasp_hand.solref = np.array([0.01, 1.0])
        for jname in ICUB_JOINTS:
            full = HAND_PREFIX + jname
            lo, hi = spec.joint(full).range
            act = spec.add_actuator(name=full, target=full, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_position(kp=cfg.servo.kp, kv=cfg.servo.kv)
            act.ctrlrange = np.array([lo + cfg.servo.limit_inset_rad, hi - cfg.servo.limit_inset_rad])
            if cfg.servo.max_torque_nm is not None:
                act.forcelimited = True
                act.forcerange = np.array([-cfg.servo.max_torque_nm, cfg.servo.max_torque_nm])
    if cfg.explicit_pairs:
        _explicit_pairs(spec)
    return spec


def build_model(cfg: SceneConfig = SceneConfig(), scene_xml: Path = SCENE_XML) -> mujoco.MjModel:
    """Compile the scene; errors name the asset."""
    spec = build_spec(cfg, scene_xml)
    try:
        return spec.compile()
    except ValueError as exc:
        raise AssetError(f"{scene_xml} (with the iCub hand): {exc}") from None


if __name__ == "__main__":  # python -m app.sim.scene: write the committed hand fit
    print(f"{HAND_COLLISION_FILE}: {len(write_hand_fit())} primitives")
