"""The paper's impedance validation (section 3.1, Fig. 3), run in MuJoCo.

A force (5 N along x by default) is applied at the grasp site for a window, then removed. Every physics
step records the simulated x, xdot and f_ext and, from the Pinocchio model, B_x (Lambda) and the velocity
term h; xddot is the forward difference of the simulated xdot (what the step integrated), and the
model-predicted error follows eq. (xcalculted):

    x_tilde' = K_D^-1 [B_x xddot + (C_x + K_B) xdot - f_ext]

The actual error x_tilde = x_d - x comes from the simulation; agreement of the two is the check.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from app.control.gains import BEHAVIORS, ImpedanceGains, load_gains
from app.control.impedance import ACTUATION_PRESETS, Actuation, ActuationPreset, ImpedanceController
from app.control.model import MODES, Mode, RobotModel
from app.sim.scene import SceneConfig
from app.sim.world import World
from app.transforms import F64

Axis = Literal["x", "y", "z"]
AXES: tuple[Axis, ...] = ("x", "y", "z")
AXIS_LABELS = ("x", "y", "z", "roll", "pitch", "yaw")
START_BASE_POS = np.array([-0.45, 0.0, 0.0])


@dataclass(frozen=True)
class ValidationConfig:
    """One validation run. Times in s, force in N (world frame, at the grasp site)."""

    behavior: str = "rigid"
    mode: Mode = "paper"
    actuation: ActuationPreset = "paper"
    force_n: float = 5.0
    axis: Axis = "x"
    t_on_s: float = 0.5
    t_off_s: float = 3.5
    duration_s: float = 12.0
    ramp_s: float = 0.05
    physics_dt_s: float = 0.001

    def __post_init__(self) -> None:
        if self.behavior not in BEHAVIORS:
            raise ValueError(f"behavior: unknown {self.behavior!r}; choose one of {', '.join(BEHAVIORS)}")
        if self.mode not in MODES:
            raise ValueError(f"mode: unknown {self.mode!r}; choose one of {', '.join(MODES)}")
        if self.actuation not in ACTUATION_PRESETS:
            raise ValueError(
                f"actuation: unknown {self.actuation!r}; choose one of {', '.join(ACTUATION_PRESETS)}"
            )
        if self.axis not in AXES:
            raise ValueError(f"axis: unknown {self.axis!r}; choose one of {', '.join(AXES)}")
        if not math.isfinite(self.force_n):
            raise ValueError("force_n: must be a finite number of newtons")
        if not 0.0 <= self.t_on_s < self.t_off_s < self.duration_s:
            raise ValueError("times: need 0 <= t_on_s < t_off_s < duration_s")


@dataclass
class ValidationResult:
    """Time series (one row per physics step) and the summary numbers of one run."""

    cfg: ValidationConfig
    gains: ImpedanceGains
    t: F64
    x: F64
    x_tilde: F64
    x_tilde_model: F64
    xdot: F64
    xddot: F64
    f_ext: F64
    saturation: F64
    damping_ratio: F64
    metrics: dict[str, float] = field(default_factory=dict)

    @property
    def forced_index(self) -> int:
        """Column of the forced axis in the 6-vectors."""
        return AXES.index(self.cfg.axis)


def _ramp(t: float, t_on: float, t_off: float, ramp: float) -> float:
    """Smooth window: raised-cosine up at t_on and down at t_off (avoids an impulse in xddot)."""

    def up(s: float) -> float:
        if s <= 0.0:
            return 0.0
        if s >= ramp:
            return 1.0
        return 0.5 - 0.5 * math.cos(math.pi * s / ramp)

    return up(t - t_on) - up(t - t_off)


def run_validation(cfg: ValidationConfig) -> ValidationResult:
    """Run the experiment in MuJoCo and compute x_tilde' from the model. Deterministic."""
    gains = load_gains(cfg.behavior)
    world = World(SceneConfig(hand_side=None, physics_dt_s=cfg.physics_dt_s))
    world.set_robot_pose(START_BASE_POS, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(2))
    world.set_arm_locked(cfg.mode == "paper")
    world.set_gripper(0.0)
    model = RobotModel(cfg.mode)
    ctrl = ImpedanceController(model, gains, Actuation.from_preset(cfg.actuation))
    s0 = world.robot_state()
    d0 = model.dynamics(s0)
    ctrl.set_target(d0.x)
    damping_ratio = np.diag(gains.damping) / (2.0 * np.sqrt(np.diag(gains.stiffness) * np.diag(d0.Lambda)))

    n = int(round(cfg.duration_s / world.dt))
    t = np.zeros(n)
    xs = np.zeros((n, 6))
    xt = np.zeros((n, 6))
    xd = np.zeros((n, 6))
    fe = np.zeros((n, 6))
    lam = np.zeros((n, 6, 6))
    hh = np.zeros((n, 6))
    sat = np.zeros(n)
    direction = np.zeros(3)
    direction[AXES.index(cfg.axis)] = 1.0
    for k in range(n):
        tk = world.t
        f = cfg.force_n * _ramp(tk, cfg.t_on_s, cfg.t_off_s, cfg.ramp_s) * direction
        world.apply_grasp_force(f)
        s = world.robot_state()
        out = ctrl.compute(s)
        dyn = model.dynamics(s)
        world.set_base_wrench(out.tau[0:6])
        if model.n_arm:
            world.set_arm_torque(out.tau[6:])
        t[k], xs[k], xt[k], xd[k] = tk, out.x, out.x_tilde, out.xdot
        fe[k, 0:3] = f  # zero torque: the generalized force on phi_e is N^T 0 = 0
        lam[k], hh[k], sat[k] = dyn.Lambda, dyn.h, out.scale
        world.step()
    xdd = np.zeros_like(xd)
    xdd[:-1] = (xd[1:] - xd[:-1]) / world.dt
    xdd[-1] = xdd[-2]
    rhs = np.einsum("kij,kj->ki", lam, xdd) + hh + xd @ gains.damping.T - fe
    x_model = np.linalg.solve(gains.stiffness, rhs.T).T
    res = ValidationResult(cfg, gains, t, xs, xt, x_model, xd, xdd, fe, sat, damping_ratio)
    res.metrics = _metrics(res, world.warnings())
    return res


def _metrics(r: ValidationResult, warnings: dict[str, int]) -> dict[str, float]:
    i = r.forced_index
    m: dict[str, float] = {}
    for a, name in enumerate(AXIS_LABELS):
        peak = float(np.max(np.abs(r.x_tilde[:, a])))
        rms = float(np.sqrt(np.mean((r.x_tilde[:, a] - r.x_tilde_model[:, a]) ** 2)))
        m[f"peak_{name}"] = peak
        m[f"rms_diff_{name}"] = rms
        m[f"rel_rms_{name}"] = rms / peak if peak > 1e-9 else float("nan")
    after = r.t >= r.cfg.t_off_s + r.cfg.ramp_s
    final = r.t >= r.cfg.duration_s - 0.5
    m["forced_rel_rms"] = m[f"rel_rms_{AXIS_LABELS[i]}"]
    m["forced_peak"] = m[f"peak_{AXIS_LABELS[i]}"]
    m["final_pos_err_m"] = float(np.max(np.linalg.norm(r.x_tilde[final, 0:3], axis=1)))
    m["final_rot_err_deg"] = float(np.degrees(np.max(np.abs(r.x_tilde[final, 3:6]))))
    settled = (np.linalg.norm(r.x_tilde[:, 0:3], axis=1) < 1e-3) & (
        np.max(np.abs(r.x_tilde[:, 3:6]), axis=1) < np.radians(0.5)
    )
    # time after release from which the error stays below 1 mm and 0.5 deg
    idx = np.nonzero(after & ~settled)[0]
    last_bad = r.t[idx[-1]] if idx.size else r.cfg.t_off_s
    m["settle_time_s"] = (
        float(last_bad - r.cfg.t_off_s) if idx.size == 0 or idx[-1] < len(r.t) - 1 else float("inf")
    )
    m["saturated_fraction"] = float(np.mean(r.saturation < 1.0))
    m["min_scale"] = float(np.min(r.saturation))
    m["mujoco_warnings"] = float(sum(warnings.values()))
    return m


def write_csv(r: ValidationResult, path: Path) -> None:
    """Time series as CSV: t, x, x_tilde, x_tilde_model, xdot, xddot, f_ext, actuation scale."""
    header = ["t_s"]
    for group in ("x", "x_tilde", "x_tilde_model", "xdot", "xddot", "f_ext"):
        header += [f"{group}_{a}" for a in AXIS_LABELS]
    header.append("actuation_scale")
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(header)
        data = np.column_stack([r.t, r.x, r.x_tilde, r.x_tilde_model, r.xdot, r.xddot, r.f_ext, r.saturation])
        for row in data:
            w.writerow([f"{v:.9g}" for v in row])


def plot(results: list[ValidationResult], path: Path) -> None:
    """Fig. 3 of the paper: per behaviour six panels (x, y, z, roll, pitch, yaw), x_tilde and x_tilde'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    fig, axes = plt.subplots(3, 2 * n, figsize=(5.2 * n * 1.6, 7.5), squeeze=False)
    for c, r in enumerate(results):
        for a, name in enumerate(AXIS_LABELS):
            ax = axes[a % 3, 2 * c + a // 3]
            scale, unit = (1e3, "mm") if a < 3 else (180 / math.pi, "deg")
            ax.plot(r.t, r.x_tilde[:, a] * scale, lw=1.6, label=r"$\tilde{x}$ (simulated)")
            ax.plot(r.t, r.x_tilde_model[:, a] * scale, "--", lw=1.2, label=r"$\tilde{x}'$ (model)")
            # a floor on the range so that 1e-20 of round-off on an unforced axis reads as zero
            floor = 1.0 if a < 3 else 0.5
            lim = max(floor, 1.15 * float(np.max(np.abs(r.x_tilde[:, a]))) * scale)
            ax.set_ylim(-lim, lim)
            ax.set_title(f"{r.cfg.behavior} [{r.cfg.mode}]: {name}", fontsize=9)
            ax.set_ylabel(f"error ({unit})", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            if a < 3:
                tw = ax.twinx()
                tw.fill_between(r.t, r.f_ext[:, a], color="tab:gray", alpha=0.15, lw=0)
                tw.set_ylim(-abs(r.cfg.force_n) * 1.1 - 1e-9, abs(r.cfg.force_n) * 1.1 + 1e-9)
                tw.tick_params(labelsize=7, colors="gray")
                if c == n - 1 and a == 0:
                    tw.set_ylabel("f_ext (N)", fontsize=8, color="gray")
            if a % 3 == 2:
                ax.set_xlabel("t (s)", fontsize=8)
        axes[0, 2 * c].legend(fontsize=7, loc="upper right")
    fig.suptitle(
        f"Actual and model-predicted end-effector error, {results[0].cfg.force_n:g} N on "
        f"{results[0].cfg.axis.upper()} (shaded: f_ext)",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summary_lines(r: ValidationResult) -> list[str]:
    """Human-readable summary: per axis peak error, RMS(x_tilde - x_tilde') / peak; return; saturation."""
    m = r.metrics
    lines = [
        f"{r.cfg.behavior} / {r.cfg.mode} mode / {r.cfg.actuation} actuation: "
        f"{r.cfg.force_n:g} N on {r.cfg.axis} from {r.cfg.t_on_s:g} s to {r.cfg.t_off_s:g} s",
        "  axis    peak |x_tilde|     RMS(x_tilde - x_tilde')   relative   damping ratio",
    ]
    for a, name in enumerate(AXIS_LABELS):
        scale, unit = (1e3, "mm ") if a < 3 else (180 / math.pi, "deg")
        rel = m[f"rel_rms_{name}"]
        rel_s = f"{100 * rel:8.3f} %" if math.isfinite(rel) and m[f"peak_{name}"] > 1e-6 else "      n/a"
        lines.append(
            f"  {name:<6} {m[f'peak_{name}'] * scale:12.4f} {unit} "
            f"{m[f'rms_diff_{name}'] * scale:16.5f} {unit}"
            f"  {rel_s}   {r.damping_ratio[a]:.2f}"
        )
    lines.append(
        f"  after release: final error {m['final_pos_err_m'] * 1e3:.4f} mm, "
        f"{m['final_rot_err_deg']:.4f} deg; "
        f"below 1 mm and 0.5 deg {m['settle_time_s']:.2f} s after the force ends"
    )
    if m["saturated_fraction"] > 0:
        lines.append(
            f"  SATURATED: the {r.cfg.actuation} actuation could not produce the commanded wrench in "
            f"{100 * m['saturated_fraction']:.1f} % of the steps (down to {100 * m['min_scale']:.1f} % of it)"
        )
    else:
        lines.append("  actuation: never saturated")
    if m["mujoco_warnings"]:
        lines.append(f"  MuJoCo warnings: {int(m['mujoco_warnings'])}")
    return lines
