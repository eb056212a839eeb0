"""Shared pieces of the benchmarks: a result row and the table printer."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Row:
    """One measurement; ``ratio`` compares it with a baseline measured in the same run."""

    bench: str
    what: str
    value: float
    unit: str
    ratio: float | None = None
    baseline: str = ""
    goal: str = ""


def best_of(fn: Callable[[], None], repeats: int = 5) -> float:
    """Best wall time (s) of ``repeats`` calls: the least disturbed by the other core's load."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def table(rows: list[Row]) -> str:
    """Markdown table of rows."""
    out = ["| bench | what | value | ratio | baseline (same run) | goal |", "|---|---|---|---|---|---|"]
    for r in rows:
        ratio = "" if r.ratio is None else f"{r.ratio:.2f}x"
        out.append(f"| {r.bench} | {r.what} | {r.value:.4g} {r.unit} | {ratio} | {r.baseline} | {r.goal} |")
    return "\n".join(out)
