"""Hand input: sources (Leap replay and live, MediaPipe landmarks, gizmo) -> HandFrame; retargeting; filters.

The public names are re-exported here one by one; the modules say how each piece works:
``frame`` (HandFrame, track files), ``source`` (the HandSource interface), ``sources`` (open_source,
track_info, track_convert), ``leap``/``leap_live`` (Leap), ``landmarks``/``landmark_socket``
(MediaPipe), ``gizmo``, ``mapping`` (device -> world), ``retarget`` (iCub joints), ``filters``
(One Euro, dropouts), ``pipeline`` (HandConfig and the chain of all of them).
"""

from app.hand.filters import FilterConfig, OneEuroConfig
from app.hand.frame import ICUB_JOINTS, HandFrame, Side, TrackError, read_track, sample_track, write_track
from app.hand.gizmo import GizmoKeyframe, GizmoSource, ScriptedGizmoSource
from app.hand.landmark_socket import LandmarkSocketSource
from app.hand.landmarks import LandmarkConfig
from app.hand.leap_live import DEFAULT_LEAP_URL, LeapWebSocketSource
from app.hand.mapping import CAMERA_ANCHOR, LEAP_ANCHOR, Anchor
from app.hand.pipeline import HandConfig, HandPipeline
from app.hand.retarget import ICUB_LOWER, ICUB_UPPER, RetargetConfig
from app.hand.source import HandSource, LiveHandSource, ReplaySource, TrackSource
from app.hand.sources import open_source, track_convert, track_info

__all__ = [
    "CAMERA_ANCHOR",
    "DEFAULT_LEAP_URL",
    "ICUB_JOINTS",
    "ICUB_LOWER",
    "ICUB_UPPER",
    "LEAP_ANCHOR",
    "Anchor",
    "FilterConfig",
    "GizmoKeyframe",
    "GizmoSource",
    "HandConfig",
    "HandFrame",
    "HandPipeline",
    "HandSource",
    "LandmarkConfig",
    "LandmarkSocketSource",
    "LeapWebSocketSource",
    "LiveHandSource",
    "OneEuroConfig",
    "ReplaySource",
    "RetargetConfig",
    "ScriptedGizmoSource",
    "Side",
    "TrackError",
    "TrackSource",
    "open_source",
    "read_track",
    "sample_track",
    "track_convert",
    "track_info",
    "write_track",
]
