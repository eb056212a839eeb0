"""DeviceSample -> HandFrame: hand selection, device-to-world mapping, mirroring, retargeting, filtering.

``HandConfig`` is the one configuration of the hand input (a TOML table ``[hand]`` maps onto it with
``HandConfig.from_dict``); ``HandPipeline`` applies it to one source's samples, in time order.

Sides: a hand's *side* is its geometric handedness. The simulation drives one iCub hand
(``sim_side``, right by default). With ``mirror="auto"`` a hand of the other side (e.g. a left hand
recorded while the sim uses a right hand) is mirrored across the participant's sagittal plane
(y = the anchor's world y), so it moves on the mirrored path and its fingers keep their angles;
"never" keeps it as it is (the HandFrame then says side="left"), "always" mirrors every hand.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from app.hand.filters import FilterConfig, GrabHold, GrabHoldConfig, TrackingFilter
from app.hand.frame import HandFrame, Side
from app.hand.landmarks import LandmarkConfig
from app.hand.mapping import CAMERA_ANCHOR, LEAP_ANCHOR, Anchor, mirror_observation
from app.hand.observation import DeviceSample, HandObservation, other_side
from app.hand.retarget import RetargetConfig, retarget
from app.transforms import F64, mat_from_quat, quat_from_mat

__all__ = ["HANDSHAKE_R_WORLD_PALM", "HandConfig", "HandPipeline", "default_palm_rotation", "pipeline_for"]

# A right hand offered for a handshake grasp of the vertical bar: fingers towards the robot (-x),
# palm facing the participant's left (-y), thumb up (+z). Columns: palm x, y, z in the world.
HANDSHAKE_R_WORLD_PALM: F64 = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


def default_palm_rotation(side: Side) -> F64:
    """The handshake palm orientation for ``side`` (the left one mirrored across the x-z plane)."""
    if side == "right":
        return HANDSHAKE_R_WORLD_PALM.copy()
    m = np.diag([1.0, -1.0, 1.0])
    R = m @ HANDSHAKE_R_WORLD_PALM @ m
    return R


@dataclass(frozen=True)
class HandConfig:
    """Hand input configuration (all sources).

    sim_side: the simulated iCub hand. mirror: "auto" | "never" | "always" (module docstring).
    select: which hand of a multi-hand frame drives the sim: "sim_side" (that side if present, else
        the first), "first", "left" or "right" (only that side; frames without it are dropouts).
    assume_side: the side of hands whose device does not say (Leap protocol v1 has no hand type).
    leap_anchor, camera_anchor: device-to-world mappings of Leap frames and camera landmarks.
    landmarks: how MediaPipe records become camera-frame observations.
    retarget, filter: see ``app.hand.retarget`` and ``app.hand.filters``.
    camera_grab_hold: the camera pipelines' grab steadying (``app.hand.filters.GrabHold``).
    """

    sim_side: Side = "right"
    mirror: Literal["auto", "never", "always"] = "auto"
    select: Literal["sim_side", "first", "left", "right"] = "sim_side"
    assume_side: Side = "right"
    leap_anchor: Anchor = LEAP_ANCHOR
    camera_anchor: Anchor = CAMERA_ANCHOR
    landmarks: LandmarkConfig = field(default_factory=LandmarkConfig)
    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    camera_grab_hold: GrabHoldConfig = field(default_factory=lambda: GrabHoldConfig(rate_rad_s=1.5))

    def __post_init__(self) -> None:
        for name, allowed in (
            ("sim_side", ("left", "right")),
            ("mirror", ("auto", "never", "always")),
            ("select", ("sim_side", "first", "left", "right")),
            ("assume_side", ("left", "right")),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"HandConfig.{name} must be one of {allowed}, got {getattr(self, name)!r}")

    @staticmethod
    def from_dict(d: dict[str, Any], where: str = "hand") -> HandConfig:
        """Build from nested plain data (a TOML table); bad keys or values raise ValueError naming them."""
        return typing.cast(HandConfig, _build(HandConfig, d, where))


def _build(cls: type, d: object, where: str) -> object:
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a table, got {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in d.items():
        if key not in fields:
            raise ValueError(f"{where}.{key}: unknown setting (known: {', '.join(sorted(fields))})")
        kwargs[key] = _convert(hints[key], value, f"{where}.{key}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _build(tp, value, where)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise ValueError(f"{where}: must be one of {typing.get_args(tp)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"{where}: must be a list, got {type(value).__name__}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ValueError(f"{where}: must have {len(args)} entries, got {len(value)}")
        return tuple(
            _convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"{where}: must be a finite number, got {value!r}")
        return float(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: must be true or false, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        return value
    return value


class HandPipeline:
    """Turns one source's DeviceSamples into HandFrames (stateful: feed samples in time order)."""

    def __init__(
        self, config: HandConfig, anchor: Anchor, source: str, grab_hold: GrabHoldConfig | None = None
    ) -> None:
        self.config = config
        self.anchor = anchor
        self.source = source
        self._hold = GrabHold(grab_hold or GrabHoldConfig())
        R0 = default_palm_rotation(config.sim_side)
        self._filter = TrackingFilter(config.filter, np.asarray(anchor.p_world_rest), quat_from_mat(R0))
        self._hand_id: int | None = None
        self._side: Side = config.sim_side

    def reset(self) -> None:
        """Forget the current track (e.g. after a reconnect)."""
        self._filter.reset()
        self._hold.reset()
        self._hand_id = None

    def _world_side(self, h: HandObservation) -> Side:
        s = h.side or self.config.assume_side
        return s if self.anchor.proper else other_side(s)

    def _select(self, hands: tuple[HandObservation, ...]) -> HandObservation | None:
        if not hands:
            return None
        sel = self.config.select
        want: Side | None = self.config.sim_side if sel == "sim_side" else (sel if sel != "first" else None)
        ok = [h for h in hands if want is None or self._world_side(h) == want]
        if not ok:
            if sel in ("left", "right"):
                return None
            ok = list(hands)
        for h in ok:
            if self._hand_id is not None and h.hand_id == self._hand_id:
                return h
        return ok[0]

    def process(self, sample: DeviceSample) -> HandFrame:
        """The HandFrame for one device sample."""
        cfg = self.config
        h = self._select(sample.hands)
        measured = None
        if h is not None:
            if h.side is None:
                h = dataclasses.replace(h, side=cfg.assume_side)
            obs = self.anchor.observation(h)  # a mirroring anchor swaps the side
            side: Side = obs.side or cfg.assume_side
            if cfg.mirror == "always" or (cfg.mirror == "auto" and side != cfg.sim_side):
                obs = mirror_observation(obs, float(self.anchor.p_world_rest[1]))
                side = other_side(side)
            measured = retarget(obs, side, cfg.retarget)
            if measured is not None and not (
                np.all(np.isfinite(measured.p_world_palm)) and np.all(np.isfinite(measured.fingers))
            ):
                measured = None
            if measured is not None:
                if self._filter.tracking and (side != self._side):
                    self._filter.reset()  # a different hand took over
                self._side = side
                self._hand_id = h.hand_id
        out = self._filter.update(sample.t_s, measured)
        raw = measured.fingers if measured is not None else out.fingers  # the curl before its filter lags
        p, q = self._hold.update(sample.t_s, out.tracked, raw, out.p_world_palm, out.q_world_palm)
        kp = out.keypoints_world
        if kp is not None and (p is not out.p_world_palm or q is not out.q_world_palm):
            # the hand's points turn and move with the palm (world frame, about the palm)
            R = mat_from_quat(q) @ mat_from_quat(out.q_world_palm).T
            kp = (kp - out.p_world_palm) @ R.T + p
        return HandFrame(
            t_s=sample.t_s,
            tracked=out.tracked,
            side=self._side,
            p_world_palm=p,
            q_world_palm=q,
            fingers=out.fingers,
            grab=out.grab,
            pinch=out.pinch,
            source=self.source,
            keypoints_world=kp,
        )


def pipeline_for(kind: Literal["leap", "camera"], config: HandConfig, source: str) -> HandPipeline:
    """A pipeline with the anchor of a device kind."""
    if kind == "leap":
        return HandPipeline(config, config.leap_anchor, source)
    return HandPipeline(config, config.camera_anchor, source, config.camera_grab_hold)
