"""Configuration of a handover round: rates, thresholds, timeouts and poses (SI units, world frame).

Defaults and why:
- ``control_dt_s = 0.01`` (100 Hz): above Astrobee's 62.5 Hz GNC rate; the rigid preset's discrete
  loop (K_B dt / B_x = 0.13) is far from its stability limit, and the FSM reacts within 10 ms.
  Physics runs at 1 kHz (``physics_dt_s``); the validation command runs the law at physics rate.
- ``alpha_mps = 0.05``: the release threshold on the gripper's speed (paper: Edsinger's velocity cue).
  While the robot merely holds the bar under impedance control the gripper moves < 5 mm/s (the hand
  closing around the bar); a person pulling moves it at 0.05-0.3 m/s. Both behaviours yield well
  above it within ~0.1 s of a pull.
- ``beta_m = 0.02``: the grasp-check aperture. Closed on the 0.03 m bar the pads stop ~0.03 m apart;
  closed on nothing they reach < 0.01 m. 0.02 m sits in the middle of that gap.
- ``wait_timeout_s = 20``: how long the robot offers (or waits for) the bar before giving up: long
  enough for a hesitant participant, short enough that a 12-round session stays under an hour.
- ``max_grasp_attempts = 3``: after three failed receptions the round is a failure (the paper counts
  every failed transfer; three keeps a round from going on forever).
- speeds: Astrobee flies at up to 0.2 m/s; we approach at 0.15 m/s with 0.1 m/s^2 (faster than the
  robot's nominal 0.0175 m/s^2, which would make a round last minutes) and turn at 0.3 rad/s.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from app.transforms import F64, quat_from_rpy

Task = Literal["r2h", "h2r", "collab"]
TASKS: tuple[Task, ...] = ("r2h", "h2r", "collab")
PlacementCue = Literal["proximity", "velocity", "either"]


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message names the file and the field."""


def _pose(p: tuple[float, float, float], yaw_deg: float) -> tuple[F64, F64]:
    return np.array(p, dtype=float), quat_from_rpy([0.0, 0.0, math.radians(yaw_deg)])


@dataclass(frozen=True)
class Poses:
    """Robot base poses (position m, yaw deg) and the bar's start pose, world frame.

    The grasp site is 0.308 m ahead of the base's centre along its x axis (arm extended), at the
    base's height. ``handover`` puts the gripper 0.06 m below the handover point (the origin), so
    the bar's upper half is free for the hand: the robot approaches the person from the front with the
    arm extended, as the paper asks.
    """

    start: tuple[float, float, float] = (-1.3, 0.0, -0.06)
    start_yaw_deg: float = 0.0
    object_bar: tuple[float, float, float] = (-0.85, 0.6, 0.0)  # the bar floats here at the start (r2h)
    object_yaw_deg: float = 90.0  # the robot faces +y to take it
    handover: tuple[float, float, float] = (-0.308, 0.0, -0.06)
    handover_yaw_deg: float = 0.0
    retract: tuple[float, float, float] = (-1.2, -0.3, -0.06)
    retract_yaw_deg: float = 0.0
    standoff_m: float = 0.15  # pre-grasp distance behind the object along the robot's x

    def base(self, name: str) -> tuple[F64, F64]:
        """A named base pose as (position, wxyz)."""
        p = getattr(self, name)
        return _pose(p, getattr(self, f"{name}_yaw_deg"))


@dataclass(frozen=True)
class MotionLimits:
    """Approach and retraction limits (m/s, m/s^2, rad/s) and the pose controller's gains."""

    v_max: float = 0.15
    a_max: float = 0.1
    w_max: float = 0.3
    kp_lin: float = 40.0  # N/m
    kd_lin: float = 45.0  # N s/m (about critical for 10 kg)
    kp_rot: float = 4.0  # N m/rad
    kd_rot: float = 3.0  # N m s/rad
    arrive_pos_m: float = 0.01
    arrive_rot_rad: float = 0.03
    arrive_speed_mps: float = 0.01


@dataclass(frozen=True)
class HandoverConfig:
    """Everything a round needs besides the task, the behaviour and the hand input."""

    physics_dt_s: float = 0.001
    control_dt_s: float = 0.01
    alpha_mps: float = 0.05
    beta_m: float = 0.02
    placement_cue: PlacementCue = "either"
    placement_radius_m: float = 0.012  # the bar's axis this close to the grasp site counts as placed
    wait_timeout_s: float = 20.0
    max_grasp_attempts: int = 3
    failure_signal_s: float = 1.5
    gripper_settle_s: float = 0.6
    hand_release_timeout_s: float = 8.0
    collab_hold_s: float = 2.0
    lost_speed_mps: float = 0.02  # a bar nobody holds, moving faster than this, is floating away
    lost_after_s: float = 1.0
    round_timeout_s: float = 120.0
    retract_s: float = 4.0  # retraction that still counts as part of the round
    behaviour_file: str = ""  # gain file; empty = the shipped presets
    actuation: Literal["paper", "astrobee"] = "paper"
    poses: Poses = field(default_factory=Poses)
    motion: MotionLimits = field(default_factory=MotionLimits)

    def __post_init__(self) -> None:
        positive = (
            "physics_dt_s",
            "control_dt_s",
            "alpha_mps",
            "beta_m",
            "placement_radius_m",
            "wait_timeout_s",
            "failure_signal_s",
            "gripper_settle_s",
            "round_timeout_s",
        )
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name}: must be a positive number, got {v!r}")
        ratio = self.control_dt_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"control_dt_s: {self.control_dt_s} s must be a whole multiple of physics_dt_s "
                f"({self.physics_dt_s} s)"
            )
        if self.placement_cue not in ("proximity", "velocity", "either"):
            raise ConfigError(
                f"placement_cue: unknown {self.placement_cue!r}; choose proximity, velocity, either"
            )
        if self.actuation not in ("paper", "astrobee"):
            raise ConfigError(f"actuation: unknown {self.actuation!r}; choose paper or astrobee")
        if self.max_grasp_attempts < 1:
            raise ConfigError("max_grasp_attempts: must be at least 1")

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return int(round(self.control_dt_s / self.physics_dt_s))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (written into every round's log)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("poses", "motion"):
                out[f.name] = {g.name: getattr(v, g.name) for g in fields(v)}
            else:
                out[f.name] = v
        return out


def load_config(path: Path) -> HandoverConfig:
    """A HandoverConfig from TOML (top-level fields, [poses], [motion]); unknown fields are errors."""
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    base = HandoverConfig()
    known = {f.name for f in fields(HandoverConfig)}
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in known:
            raise ConfigError(f"{path}: {key}: unknown field")
        if key in ("poses", "motion"):
            sub = getattr(base, key)
            sub_known = {f.name for f in fields(sub)}
            bad = set(value) - sub_known
            if bad:
                raise ConfigError(f"{path}: {key}.{sorted(bad)[0]}: unknown field")
            value = replace(sub, **{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
        kwargs[key] = value
    try:
        return replace(base, **kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{path}: {exc}") from None
