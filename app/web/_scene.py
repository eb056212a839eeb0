"""MuJoCo model -> viser scene: batched meshes created once per client scene, then pose updates only.

``GeomTable.from_model`` sorts the visual geoms (group < 3, alpha > 0; group 3 is collision-only and
group 4+ helpers) into batches: one unit mesh per primitive kind scaled per instance (boxes, spheres,
ellipsoids, cylinders, planes), one mesh per capsule size, one per distinct mesh asset (the iCub
hand's STLs), each split into static geoms (welded to the world: sent once) and moving ones.
A ``Snapshot`` is what a session loop publishes after a tick: the world poses of the moving geoms and
the colours of all, copied, so the scene pusher never reads MjData while physics runs.
``SceneStream`` is one client's copy of the scene: ``build()`` sends the meshes, ``push(snapshot)``
sends the changed poses, colours (the signal light) and the hand's opacity (faded when untracked).

Frames: every pose is the geom frame in the world frame (z up, m, wxyz), which is the frame MuJoCo's
mesh vertices and primitive sizes are expressed in; cylinders and capsules are along their local z.
"""

from __future__ import annotations

import contextlib
import hashlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
import trimesh

from app.sim.scene import HAND_PREFIX
from app.transforms import F64

if TYPE_CHECKING:
    import viser

__all__ = [
    "Batch",
    "GeomTable",
    "SceneStream",
    "Snapshot",
    "configure_lighting",
    "quat_mul_rows",
    "snapshot_of",
]

#: Opacity of the hand's meshes while the hand is not tracked (1 = opaque).
UNTRACKED_HAND_OPACITY = 0.3
#: Half-size (m) used for MuJoCo's infinite planes (size 0).
_INFINITE_PLANE_HALF_M = 10.0
_PLANE_THICKNESS_M = 0.001
#: Pose changes below this (m, and quaternion components) are not sent (sub-micrometre jitter).
POSE_EPS = 1e-6


def quat_mul_rows(a: F64, b: F64) -> F64:
    """Row-wise Hamilton products a[i] * b[i] of (N, 4) wxyz quaternion arrays (app.transforms.quat_mul)."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


# ---- unit meshes -------------------------------------------------------------------------------------


def _unit_box() -> tuple[np.ndarray, np.ndarray]:
    """Cube [-1, 1]^3 with unshared vertices per face (flat normals); scale by the half-sizes."""
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    box.unmerge_vertices()
    return np.asarray(box.vertices), np.asarray(box.faces)


def _unit_sphere() -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return np.asarray(s.vertices), np.asarray(s.faces)


def _unit_cylinder(n: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Radius 1, z in [-1, 1] (MuJoCo's cylinder axis); caps with their own vertices (sharp edges)."""
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    side = np.concatenate([np.c_[ring, -np.ones(n)], np.c_[ring, np.ones(n)]])
    i = np.arange(n)
    j = (i + 1) % n
    side_f = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
    verts = [side]
    faces = [side_f]
    base = 2 * n
    for z, flip in ((-1.0, True), (1.0, False)):
        cap = np.concatenate([np.c_[ring, np.full(n, z)], [[0.0, 0.0, z]]])
        c = base + n
        f = np.stack([base + i, base + j, np.full(n, c)], 1)
        faces.append(f[:, ::-1] if flip else f)
        verts.append(cap)
        base += n + 1
    return np.concatenate(verts), np.concatenate(faces)


def _capsule(radius: float, half_length: float) -> tuple[np.ndarray, np.ndarray]:
    c = trimesh.creation.capsule(height=2.0 * half_length, radius=radius, count=[24, 24])
    return np.asarray(c.vertices), np.asarray(c.faces)


# ---- the table -------------------------------------------------------------------------------------


@dataclass
class Batch:
    """Geoms drawn with one batched mesh. ``rows``: indices into the table's dynamic arrays (moving
    batches) or None (static: ``positions``/``wxyzs`` are final)."""

    name: str
    vertices: np.ndarray  # (V, 3) float32, geom frame
    faces: np.ndarray  # (F, 3) uint32
    geoms: np.ndarray  # (N,) geom ids
    scales: np.ndarray | None  # (N, 3) or None
    flat_shading: bool
    hand: bool  # the participant's hand: faded while untracked
    rows: np.ndarray | None = None
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    wxyzs: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))


@dataclass
class GeomTable:
    """The visual geoms of a model, batched (module docstring). Built once; shared by all streams."""

    batches: list[Batch]
    dyn_geoms: np.ndarray  # (Nd,) geom ids whose pose is published in snapshots
    dyn_bodies: np.ndarray  # (Nd,) their bodies
    dyn_geom_quat: np.ndarray  # (Nd, 4) geom-in-body orientations (constant)
    visual_geoms: np.ndarray  # every drawn geom id (their colours are published)
    skipped: list[str]  # geoms that could not be drawn, with why
    ngeom: int  # geoms in the model the table was built from

    @staticmethod
    def from_model(m: mujoco.MjModel) -> GeomTable:
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        groups: dict[tuple[Any, ...], list[int]] = {}
        meta: dict[tuple[Any, ...], tuple[str, np.ndarray, np.ndarray, bool]] = {}
        skipped: list[str] = []
        unit_box, unit_sphere, unit_cyl = _unit_box(), _unit_sphere(), _unit_cylinder()
        mesh_keys: dict[int, str] = {}
        visual: list[int] = []
        for g in range(m.ngeom):
            if m.geom_group[g] >= 3 or m.geom_rgba[g, 3] <= 0.0:
                continue
            body = int(m.geom_bodyid[g])
            static = bool(m.body_weldid[body] == 0 and m.body_mocapid[body] == -1)
            hand = m.body(body).name.startswith(HAND_PREFIX)
            typ = mujoco.mjtGeom(m.geom_type[g])
            size = m.geom_size[g]
            label = m.geom(g).name or f"geom{g}"
            if typ == mujoco.mjtGeom.mjGEOM_BOX:
                key: tuple[Any, ...] = ("box",)
                meta.setdefault(key, ("box", *unit_box, True))
            elif typ in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
                key = ("sphere",)
                meta.setdefault(key, ("sphere", *unit_sphere, False))
            elif typ == mujoco.mjtGeom.mjGEOM_CYLINDER:
                key = ("cylinder",)
                meta.setdefault(key, ("cylinder", *unit_cyl, False))
            elif typ == mujoco.mjtGeom.mjGEOM_PLANE:
                key = ("plane",)
                meta.setdefault(key, ("plane", *unit_box, True))
            elif typ == mujoco.mjtGeom.mjGEOM_CAPSULE:
                r, h = round(float(size[0]), 6), round(float(size[1]), 6)
                key = ("capsule", r, h)
                meta.setdefault(key, (f"capsule_{len(meta)}", *_capsule(r, h), False))
            elif typ == mujoco.mjtGeom.mjGEOM_MESH:
                mid = int(m.geom_dataid[g])
                if mid not in mesh_keys:
                    v, f = _mesh_arrays(m, mid)
                    digest = hashlib.sha1(v.tobytes() + f.tobytes()).hexdigest()[:12]
                    mesh_keys[mid] = digest
                    meta.setdefault(("mesh", digest), (f"mesh_{digest}", v, f, False))
                key = ("mesh", mesh_keys[mid])
            else:
                skipped.append(f"{label}: geom type {typ.name} is not drawn")
                continue
            visual.append(g)
            groups.setdefault((*key, static, hand), []).append(g)

        dyn: list[int] = []
        batches: list[Batch] = []
        for gkey, geoms in groups.items():
            *key_l, static, hand = gkey
            key = tuple(key_l)
            base, verts, faces, flat = meta[key]
            ids = np.array(geoms, dtype=np.int64)
            scales = _instance_scales(m, key[0], ids)
            name = f"{base}_{'static' if static else 'moving'}{'_hand' if hand else ''}"
            b = Batch(
                name=name,
                vertices=np.asarray(verts, dtype=np.float32),
                faces=np.asarray(faces, dtype=np.uint32),
                geoms=ids,
                scales=scales,
                flat_shading=flat,
                hand=hand,
            )
            b.positions = d.geom_xpos[ids].copy()
            b.wxyzs = np.array([_mat_to_quat(d.geom_xmat[g]) for g in ids])
            if not static:
                b.rows = np.arange(len(dyn), len(dyn) + len(ids))
                dyn.extend(geoms)
            batches.append(b)
        dyn_ids = np.array(dyn, dtype=np.int64)
        return GeomTable(
            batches=batches,
            dyn_geoms=dyn_ids,
            dyn_bodies=np.asarray(m.geom_bodyid[dyn_ids], dtype=np.int64),
            dyn_geom_quat=np.asarray(m.geom_quat[dyn_ids], dtype=np.float64).copy(),
            visual_geoms=np.array(visual, dtype=np.int64),
            skipped=skipped,
            ngeom=int(m.ngeom),
        )

    @property
    def n_nodes(self) -> int:
        """Scene nodes one stream creates (one per batch)."""
        return len(self.batches)


def _mat_to_quat(xmat: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(xmat, dtype=np.float64))
    return q


def _mesh_arrays(m: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    va, vn = int(m.mesh_vertadr[mesh_id]), int(m.mesh_vertnum[mesh_id])
    fa, fn = int(m.mesh_faceadr[mesh_id]), int(m.mesh_facenum[mesh_id])
    return np.asarray(m.mesh_vert[va : va + vn], dtype=np.float32), np.asarray(
        m.mesh_face[fa : fa + fn], dtype=np.uint32
    )


def _instance_scales(m: mujoco.MjModel, kind: str, ids: np.ndarray) -> np.ndarray | None:
    size = np.asarray(m.geom_size[ids], dtype=np.float64)
    if kind == "box":
        return size.copy()
    if kind == "sphere":
        ellipsoid = m.geom_type[ids] == mujoco.mjtGeom.mjGEOM_ELLIPSOID
        return np.where(ellipsoid[:, None], size, size[:, :1].repeat(3, axis=1))
    if kind == "cylinder":
        return np.c_[size[:, 0], size[:, 0], size[:, 1]]
    if kind == "plane":
        half = np.where(size[:, :2] > 0, size[:, :2], _INFINITE_PLANE_HALF_M)
        return np.c_[half, np.full(len(ids), _PLANE_THICKNESS_M)]
    return None  # capsules and meshes carry their size in the vertices


# ---- snapshots ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Snapshot:
    """World state for drawing, copied after a tick by the session loop (immutable once published).

    seq: increases with every published snapshot of a session; t_s: simulated time (s);
    p_world_geom (Nd, 3) m and q_world_geom (Nd, 4) wxyz: the moving geoms (GeomTable.dyn_geoms order);
    rgba (Nv, 4): colours of GeomTable.visual_geoms; hand_tracked: False fades the hand.
    """

    seq: int
    t_s: float
    p_world_geom: np.ndarray
    q_world_geom: np.ndarray
    rgba: np.ndarray
    hand_tracked: bool


def snapshot_of(
    table: GeomTable, m: mujoco.MjModel, d: mujoco.MjData, seq: int, hand_tracked: bool
) -> Snapshot:
    """Copy what the table draws out of ``d`` (call from the thread that steps ``d``)."""
    q = quat_mul_rows(d.xquat[table.dyn_bodies], table.dyn_geom_quat)
    return Snapshot(
        seq=seq,
        t_s=float(d.time),
        p_world_geom=d.geom_xpos[table.dyn_geoms].copy(),
        q_world_geom=q,
        rgba=m.geom_rgba[table.visual_geoms].copy(),
        hand_tracked=hand_tracked,
    )


# ---- one client's scene -----------------------------------------------------------------------------


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.max(np.abs(a - b)) < POSE_EPS)


def _pose_sender(handle: Any) -> Any:
    """A function ``send(p, q)`` that updates a batched mesh's instance poses in ONE message.

    viser's public setters send one message per property and spend ~75 us each in generic type
    casting; this queues one ``SceneNodeUpdateMessage`` with both arrays (float32, what the setters
    would send) through the handle's scene API and keeps the handle's props in step: 5x cheaper
    (measured), and half the messages for viser's event loop to serialize. It relies on viser 1.1's
    internals (``handle._impl.api._queue_scene_message``); when they are not there it falls back to
    the public setters.
    """
    try:
        from viser._messages import SceneNodeUpdateMessage

        impl = handle._impl
        queue = impl.api._queue_scene_message
        props = impl.props
        name = impl.name
        _ = props.batched_positions, props.batched_wxyzs
    except (ImportError, AttributeError):

        def send_public(p: np.ndarray, q: np.ndarray) -> None:
            handle.batched_positions = p
            handle.batched_wxyzs = q

        return send_public

    def send(p: np.ndarray, q: np.ndarray) -> None:
        p32 = np.ascontiguousarray(p, dtype=np.float32)
        q32 = np.ascontiguousarray(q, dtype=np.float32)
        props.batched_positions = p32
        props.batched_wxyzs = q32
        queue(SceneNodeUpdateMessage(name, {"batched_positions": p32.copy(), "batched_wxyzs": q32.copy()}))

    return send


class SceneStream:
    """One client scene's copy of a session's world (module docstring).

    ``scene`` is a client-scoped ``SceneApi`` (``client.scene``); nodes are named ``{root}/{batch}``.
    Call ``build`` once, then ``push`` from the server's one scene worker.
    """

    def __init__(self, scene: viser.SceneApi, table: GeomTable, root: str = "/world") -> None:
        self.scene = scene
        self.table = table
        self.root = root
        self._handles: list[Any] = []
        self._senders: list[Any] = []
        self._colour_index = {int(g): i for i, g in enumerate(table.visual_geoms)}
        self._last_seq = -1
        self._last_rgba: np.ndarray | None = None
        self._hand_tracked = True
        self._last_pose: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.updates_sent = 0

    def build(self, snap: Snapshot | None) -> None:
        """Create every batch in the client scene (meshes travel once)."""
        for i, b in enumerate(self.table.batches):
            pos, wxyz = b.positions, b.wxyzs
            if b.rows is not None and snap is not None:
                pos, wxyz = snap.p_world_geom[b.rows], snap.q_world_geom[b.rows]
                self._last_pose[i] = (pos, wxyz)
            colours = self._colours(b, snap)
            h = self.scene.add_batched_meshes_simple(
                f"{self.root}/{b.name}",
                vertices=b.vertices,
                faces=b.faces,
                batched_wxyzs=wxyz,
                batched_positions=pos,
                batched_scales=b.scales,
                batched_colors=colours[:, :3],
                batched_opacities=colours[:, 3] if np.any(colours[:, 3] < 1.0) else None,
                lod="off",
                flat_shading=b.flat_shading,
                cast_shadow=False,
                receive_shadow=False,
            )
            self._handles.append(h)
            self._senders.append(_pose_sender(h))
        if snap is not None:
            self._last_seq = snap.seq
            self._last_rgba = snap.rgba.copy()
            if not snap.hand_tracked:
                self._set_hand_opacity(UNTRACKED_HAND_OPACITY)
            self._hand_tracked = snap.hand_tracked

    def _colours(self, b: Batch, snap: Snapshot | None) -> np.ndarray:
        if snap is None:
            return np.ones((len(b.geoms), 4))
        idx = [self._colour_index[int(g)] for g in b.geoms]
        return np.asarray(snap.rgba[idx], dtype=np.float64)

    def _set_hand_opacity(self, opacity: float | None) -> None:
        for b, h in zip(self.table.batches, self._handles, strict=True):
            if b.hand:
                h.opacity = opacity

    def push(self, snap: Snapshot | None) -> bool:
        """Send what changed since the last push (poses, colours, hand fade); False when nothing did.

        A batch whose poses moved less than ``POSE_EPS`` (m, and quaternion components) since it was
        last sent is skipped: each property set costs tens of microseconds of viser's Python.
        """
        if snap is None or snap.seq == self._last_seq or not self._handles:
            return False
        self._last_seq = snap.seq
        sent = False
        for i, b in enumerate(self.table.batches):
            if b.rows is None:
                continue
            p = snap.p_world_geom[b.rows]
            q = snap.q_world_geom[b.rows]
            last = self._last_pose.get(i)
            if last is not None and _close(last[0], p) and _close(last[1], q):
                continue
            self._senders[i](p, q)
            self._last_pose[i] = (p, q)
            sent = True
        if self._last_rgba is None or not np.array_equal(snap.rgba, self._last_rgba):
            for b, h in zip(self.table.batches, self._handles, strict=True):
                h.batched_colors = self._colours(b, snap)[:, :3]
            self._last_rgba = snap.rgba.copy()
            sent = True
        if snap.hand_tracked != self._hand_tracked:
            self._set_hand_opacity(None if snap.hand_tracked else UNTRACKED_HAND_OPACITY)
            self._hand_tracked = snap.hand_tracked
            sent = True
        if sent:
            self.updates_sent += 1
        return sent

    def reset(self) -> None:
        """Make the next push send poses and colours in full (the stream now shows another session)."""
        self._last_seq = -1
        self._last_rgba = None
        self._last_pose.clear()

    def remove(self) -> None:
        """Remove this stream's nodes (the client stays connected)."""
        for h in self._handles:
            with contextlib.suppress(Exception):  # the client may be gone already
                h.remove()
        self._handles.clear()
        self._senders.clear()


def configure_lighting(scene: viser.SceneApi, m: mujoco.MjModel, ambient: float = 1.2) -> None:
    """The model's lights as viser point lights (``/lights/<name>``) plus a hemisphere light for the
    ambient part. No environment map and no shadows: both cost a lot on software WebGL (measured in
    headless Chromium: 18 fps with the map, 45 without, 2 with viser's shadowed default lights)."""
    scene.configure_default_lights(enabled=False, cast_shadow=False)
    scene.configure_environment_map(None)
    scene.add_light_hemisphere(
        "/lights/ambient",
        sky_color=(255, 255, 255),
        ground_color=(120, 120, 130),
        intensity=ambient,
        position=(0.0, 0.0, 1.0),  # sky along +z
    )
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for i in range(m.nlight):
        diffuse = np.asarray(m.light_diffuse[i], dtype=float)
        colour = tuple(int(v) for v in np.clip(diffuse / max(float(diffuse.max()), 1e-9) * 255, 0, 255))
        scene.add_light_point(
            f"/lights/{m.light(i).name or i}",
            color=(colour[0], colour[1], colour[2]),
            intensity=float(diffuse.max()) * 1.5,
            distance=0.0,
            decay=1.0,
            position=(float(d.light_xpos[i, 0]), float(d.light_xpos[i, 1]), float(d.light_xpos[i, 2])),
        )
