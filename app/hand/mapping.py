"""Device frame -> world frame: axis conversion, scale and anchor, and left/right mirroring.

World (z up, metres): the handover point (bar centre) is the origin, the robot comes from -x, the
participant floats at +x facing -x, so the participant's right is +y and up is +z.

``Anchor`` maps a device point p_dev (metres, device axes) to the world:

    p_world = p_world_rest + scale * A @ (p_dev - p_device_rest)

A is a 3x3 orthogonal matrix (rows given as ``axes``). ``p_device_rest`` is where a hand rests over
the device and ``p_world_rest`` where that hand lands in the scene; ``scale`` > 1 amplifies motion.
Directions (palm normal, finger direction) map by A alone. An improper A (det -1, a mirror) turns a
right hand into a left one; the pipeline tracks that.

Presets:
- ``LEAP_ANCHOR``: Leap x (user's right) -> world +y, Leap y (up) -> world +z, Leap z (towards the
  user) -> world +x; a hand 200 mm above the device centre lands 0.13 m in front of the handover point
  on the participant's side, (0.13, 0, 0).
- ``CAMERA_ANCHOR``: a webcam in front of the participant looking at them (unmirrored image):
  camera x (image right) -> world -y, camera y (image down) -> world -z, camera z (away from the camera,
  towards the participant) -> world +x. A hand centred in the image 0.5 m from the camera lands at
  (0.13, 0, 0); a palm shown to the camera faces the robot (world -x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from app.hand.observation import HandObservation, other_side
from app.transforms import F64

__all__ = [
    "CAMERA_ANCHOR",
    "CAMERA_AXES",
    "LEAP_ANCHOR",
    "LEAP_AXES",
    "Anchor",
    "mirror_observation",
]

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

# Rows of A (world = A @ device).
LEAP_AXES: Mat3 = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
CAMERA_AXES: Mat3 = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))


def _check_vec(name: str, v: object) -> None:
    if not (isinstance(v, tuple | list) and len(v) == 3 and all(isinstance(x, int | float) for x in v)):
        raise ValueError(f"{name} must be 3 numbers, got {v!r}")
    if not all(math.isfinite(float(x)) for x in v):
        raise ValueError(f"{name} must be finite, got {v!r}")


@dataclass(frozen=True)
class Anchor:
    """Device-to-world mapping (see the module docstring). Units: metres; ``scale`` is unitless."""

    axes: Mat3 = LEAP_AXES
    scale: float = 1.0
    p_device_rest: Vec3 = (0.0, 0.2, 0.0)
    p_world_rest: Vec3 = (0.13, 0.0, 0.0)
    _A: F64 = field(init=False, repr=False, compare=False)
    _proper: bool = field(init=False, repr=False, compare=False)
    _sAt: F64 = field(init=False, repr=False, compare=False)
    _At: F64 = field(init=False, repr=False, compare=False)
    _offset: F64 = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.axes, tuple | list) and len(self.axes) == 3):
            raise ValueError(f"Anchor.axes must be 3 rows of 3 numbers, got {self.axes!r}")
        for i, row in enumerate(self.axes):
            _check_vec(f"Anchor.axes[{i}]", row)
        a = np.array(self.axes, dtype=np.float64)
        if float(np.max(np.abs(a @ a.T - np.eye(3)))) > 1e-6:
            raise ValueError(
                f"Anchor.axes must be an orthogonal matrix (rotation or mirror), got {self.axes!r}"
            )
        if not (isinstance(self.scale, int | float) and math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"Anchor.scale must be a positive number, got {self.scale!r}")
        _check_vec("Anchor.p_device_rest", self.p_device_rest)
        _check_vec("Anchor.p_world_rest", self.p_world_rest)
        object.__setattr__(self, "_A", a)
        object.__setattr__(self, "_proper", bool(np.linalg.det(a) > 0.0))
        # Cached for the per-frame maps: p_world = p_dev @ (s A)^T + (p_world_rest - s A p_device_rest).
        object.__setattr__(self, "_sAt", self.scale * a.T)
        object.__setattr__(self, "_At", a.T.copy())
        object.__setattr__(
            self,
            "_offset",
            np.asarray(self.p_world_rest, dtype=np.float64) - self.scale * a @ np.asarray(self.p_device_rest),
        )

    @property
    def matrix(self) -> F64:
        """A (3, 3): world = A @ device for directions."""
        return self._A.copy()

    @property
    def proper(self) -> bool:
        """True for a rotation (keeps handedness), False for a mirror."""
        return self._proper

    def point(self, p_dev: F64) -> F64:
        """Map points (..., 3) from the device frame to the world frame."""
        return np.asarray(p_dev, dtype=np.float64) @ self._sAt + self._offset

    def direction(self, v_dev: F64) -> F64:
        """Map directions (..., 3) from the device frame to the world frame (no scale, no offset)."""
        return np.asarray(v_dev, dtype=np.float64) @ self._At

    def observation(self, obs: HandObservation) -> HandObservation:
        """The observation in world coordinates; a mirror mapping swaps its side."""
        side = obs.side
        if side is not None and not self.proper:
            side = other_side(side)
        return HandObservation(
            side=side,
            p_palm=self.point(obs.p_palm),
            normal=None if obs.normal is None else self.direction(obs.normal),
            direction=None if obs.direction is None else self.direction(obs.direction),
            keypoints=None if obs.keypoints is None else self.point(obs.keypoints),
            tips=None if obs.tips is None else self.point(obs.tips),
            n_tips=obs.n_tips,
            grab=obs.grab,
            pinch=obs.pinch,
            sphere_radius_m=None if obs.sphere_radius_m is None else obs.sphere_radius_m * self.scale,
            hand_id=obs.hand_id,
        )


LEAP_ANCHOR = Anchor()
CAMERA_ANCHOR = Anchor(axes=CAMERA_AXES, p_device_rest=(0.0, 0.0, 0.5))


def mirror_observation(obs: HandObservation, y0: float = 0.0) -> HandObservation:
    """Mirror a world-frame observation across the plane y = y0 (the participant's sagittal plane).

    A left hand becomes a right hand moving the same way on the other side of the plane.
    """
    m = np.array([1.0, -1.0, 1.0])
    off = np.array([0.0, 2.0 * y0, 0.0])

    def pt(p: F64 | None) -> F64 | None:
        return None if p is None else p * m + off

    def vec(v: F64 | None) -> F64 | None:
        return None if v is None else v * m

    p = pt(obs.p_palm)
    assert p is not None
    return replace(
        obs,
        side=None if obs.side is None else other_side(obs.side),
        p_palm=p,
        normal=vec(obs.normal),
        direction=vec(obs.direction),
        keypoints=pt(obs.keypoints),
        tips=pt(obs.tips),
    )
