"""Figures of the analysis, drawn with matplotlib's object API (no pyplot state, Agg canvas).

- :func:`questionnaire_figure`: the paper's Fig. 5: a grid of panels, rows = tasks, columns =
  statements (3 x 3 for the paper's design), each with the mean and SD of the per-participant
  means per behaviour, and the Holm-adjusted Wilcoxon p-value of rigid vs compliant.
- :func:`metrics_figure`: one panel per objective metric, mean and SD per task and behaviour.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

BEHAVIOUR_COLOURS = {"rigid": "#3b6ea8", "compliant": "#e0913a"}
TASK_LABELS = {"r2h": "Robot-to-human", "h2r": "Human-to-robot", "collab": "Collaborative"}

#: (mean, sd, n) of one bar; NaN mean = no data.
Bar = tuple[float, float, int]


@dataclass(frozen=True)
class FigureInfo:
    """A saved figure: its PNG bytes, the panel grid (rows, columns), the axes count and the
    image size in pixels (width, height)."""

    name: str
    png: bytes
    grid: tuple[int, int]
    n_axes: int
    size_px: tuple[int, int]


def p_label(p: float) -> str:
    """A p-value as printed in figures and tables: 4 decimals, ``< 0.0001`` below."""
    if p is None or not math.isfinite(p):
        return "n/a"
    return "< 0.0001" if p < 1e-4 else f"{p:.4f}"


def questionnaire_figure(
    bars: Mapping[tuple[str, str, str], Bar],
    tasks: Sequence[str],
    statements: Sequence[str],
    behaviours: Sequence[str],
    pvalues: Mapping[tuple[str, str], float] | None = None,
    scale: tuple[int, int] = (1, 9),
    constructs: Mapping[str, str] | None = None,
) -> Figure:
    """Rows = ``tasks``, columns = ``statements``; ``bars[(task, behaviour, statement)]`` is
    (mean, sd, n); ``pvalues[(task, statement)]`` is printed above each panel."""
    n_rows, n_cols = max(len(tasks), 1), max(len(statements), 1)
    width, height = 2.6 * n_cols + 1.0, 2.3 * n_rows + 0.8
    fig = Figure(figsize=(width, height))
    # fixed margins (inches) instead of a layout engine: as good here and twice as fast to draw
    fig.subplots_adjust(
        left=1.0 / width, right=1 - 0.15 / width, bottom=0.35 / height, top=1 - 0.65 / height,
        wspace=0.12, hspace=0.45,
    )  # fmt: skip
    axes = fig.subplots(n_rows, n_cols, squeeze=False, sharey=True)
    lo, hi = scale
    for i, task in enumerate(tasks or [""]):
        for j, sid in enumerate(statements or [""]):
            ax = axes[i][j]
            xs = list(range(len(behaviours)))
            means = [bars.get((task, b, sid), (math.nan, math.nan, 0))[0] for b in behaviours]
            sds = [bars.get((task, b, sid), (math.nan, math.nan, 0))[1] for b in behaviours]
            heights = [0.0 if not math.isfinite(m) else m - lo for m in means]
            ax.bar(
                xs,
                heights,
                bottom=lo,
                yerr=[0.0 if not math.isfinite(s) else s for s in sds],
                color=[BEHAVIOUR_COLOURS.get(b, "#888888") for b in behaviours],
                capsize=4,
                edgecolor="black",
                linewidth=0.5,
            )
            ax.set_xticks(xs, [b.capitalize() for b in behaviours])
            ax.set_ylim(lo, hi + 0.9)
            ax.set_yticks(range(lo, hi + 1, 2 if hi - lo > 6 else 1))
            ax.grid(axis="y", linewidth=0.3, alpha=0.6)
            if pvalues is not None and (task, sid) in pvalues:
                ax.set_title(f"p(Holm) = {p_label(pvalues[(task, sid)])}", fontsize=8)
            if i == 0:
                construct = (constructs or {}).get(sid, "")
                ax.annotate(
                    f"{sid}" + (f" ({construct})" if construct else ""),
                    xy=(0.5, 1.2),
                    xycoords="axes fraction",
                    ha="center",
                    fontsize=10,
                    fontweight="bold",
                )
            if j == 0:
                ax.set_ylabel(f"{TASK_LABELS.get(task, task)}\nanswer ({lo}-{hi})", fontsize=9)
    return fig


def metrics_figure(
    bars: Mapping[tuple[str, str, str], Bar],
    tasks: Sequence[str],
    metrics: Sequence[tuple[str, str, str]],
    behaviours: Sequence[str],
) -> Figure:
    """One panel per metric ``(name, label, unit)``; ``bars[(task, behaviour, metric)]`` = (mean, sd, n)."""
    n = max(len(metrics), 1)
    n_cols = min(n, 3)
    n_rows = math.ceil(n / n_cols)
    width, height = 3.6 * n_cols, 2.6 * n_rows
    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(
        left=0.65 / width, right=1 - 0.15 / width, bottom=0.35 / height, top=1 - 0.35 / height,
        wspace=0.35, hspace=0.5,
    )  # fmt: skip
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    width = 0.8 / max(len(behaviours), 1)
    for k, (name, label, unit) in enumerate(metrics):
        ax = axes[k // n_cols][k % n_cols]
        for bi, b in enumerate(behaviours):
            xs = [ti + (bi - (len(behaviours) - 1) / 2) * width for ti in range(len(tasks))]
            vals = [bars.get((t, b, name), (math.nan, math.nan, 0)) for t in tasks]
            ax.bar(
                xs,
                [v[0] if math.isfinite(v[0]) else 0.0 for v in vals],
                width=width,
                yerr=[v[1] if math.isfinite(v[1]) else 0.0 for v in vals],
                color=BEHAVIOUR_COLOURS.get(b, "#888888"),
                capsize=3,
                edgecolor="black",
                linewidth=0.5,
                label=b.capitalize(),
            )
        ax.set_xticks(range(len(tasks)), list(tasks))
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(unit, fontsize=8)
        ax.grid(axis="y", linewidth=0.3, alpha=0.6)
        if k == 0 and tasks and behaviours:
            ax.legend(fontsize=7)
    for k in range(len(metrics), n_rows * n_cols):
        axes[k // n_cols][k % n_cols].set_visible(False)
    return fig


def render(fig: Figure, name: str, dpi: int = 120) -> FigureInfo:
    """PNG bytes of ``fig`` and its structure (the grid of the first axes' subplot spec)."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    png = buf.getvalue()
    width, height = png_size(png)
    visible = [ax for ax in fig.axes if ax.get_visible()]
    spec = fig.axes[0].get_subplotspec() if fig.axes else None
    grid = spec.get_gridspec().get_geometry() if spec is not None else (0, 0)
    return FigureInfo(
        name=name, png=png, grid=(int(grid[0]), int(grid[1])), n_axes=len(visible), size_px=(width, height)
    )


def png_size(png: bytes) -> tuple[int, int]:
    """(width, height) in pixels from a PNG's IHDR chunk."""
    if png[:8] != b"\x89PNG\r\n\x1a\n" or png[12:16] != b"IHDR":
        raise ValueError("not a PNG image")
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
