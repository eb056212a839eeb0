"""Round schedules: the order in which one participant meets the study's conditions.

A condition is a (task, behaviour) pair (:attr:`StudyConfig.conditions`, n of them); each participant
meets every condition ``repetitions`` times, so a schedule has ``n * repetitions`` rounds, numbered
0 .. N-1. ``Round.repetition`` counts from 1: it is the how-many-th time this participant meets the
round's condition. Schemes:

- ``blocked``: the conditions in a shuffled order, then again in a fresh shuffle, ``repetitions``
  blocks in all. A block never starts with the condition that ended the previous one (the first
  element is swapped with a uniformly chosen other position when it would; this keeps every allowed
  order equally likely).
- ``random``: a uniformly random order of the whole multiset (every condition ``repetitions`` times)
  among the orders with no condition twice in a row. Built constructively, one round at a time,
  choosing each condition with probability proportional to the number of valid completions (counted
  exactly, memoised): no rejection loop, always terminates, and exactly uniform.
- ``latin``: a Williams design, balanced for first-order carry-over across participants. For even n
  the square has n rows: row 0 is ``0, 1, n-1, 2, n-2, ...`` and row r adds r (mod n); every
  ordered pair of distinct conditions is adjacent exactly once over the n rows. For odd n the n
  mirrored rows are appended (2n rows). Participant ``index`` gets row ``index mod rows``; with
  several repetitions the same row is run again (row, row, ...), so each block is balanced and the
  block junction (last -> first of the row) never repeats a condition. No randomness: the
  condition numbering is the config order (task-major).

Randomness comes only from the injected ``numpy.random.Generator``. The schedule itself (not only
the seed) is stored in session.json: ``Schedule.to_json()`` / ``Schedule.from_json()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from study.config import BEHAVIOURS, SCHEMES, TASKS, Behaviour, Condition, Scheme, StudyConfig, Task


class ScheduleError(ValueError):
    """A schedule that cannot be built or a stored schedule that is malformed."""


@dataclass(frozen=True)
class Round:
    """One scheduled round: ``index`` 0-based position, ``repetition`` 1-based occurrence count."""

    index: int
    task: Task
    behaviour: Behaviour
    repetition: int

    @property
    def condition(self) -> Condition:
        return Condition(self.task, self.behaviour)

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "task": self.task,
            "behaviour": self.behaviour,
            "repetition": self.repetition,
        }


@dataclass(frozen=True)
class Schedule:
    """The ordered rounds of one participant and the scheme that produced them."""

    scheme: Scheme
    rounds: tuple[Round, ...]

    def __len__(self) -> int:
        return len(self.rounds)

    def __getitem__(self, index: int) -> Round:
        return self.rounds[index]

    def conditions(self) -> list[Condition]:
        return [r.condition for r in self.rounds]

    def to_json(self) -> dict[str, Any]:
        return {"scheme": self.scheme, "rounds": [r.to_json() for r in self.rounds]}

    @classmethod
    def from_json(cls, data: Any) -> Schedule:
        """Parse and check a stored schedule (indices 0..N-1 in order, known tasks/behaviours)."""
        if not isinstance(data, dict) or data.get("scheme") not in SCHEMES:
            raise ScheduleError(f"schedule: expected {{'scheme': one of {SCHEMES}, 'rounds': [...]}}")
        raw = data.get("rounds")
        if not isinstance(raw, list):
            raise ScheduleError("schedule.rounds: expected a list")
        rounds = []
        for i, item in enumerate(raw):
            where = f"schedule.rounds[{i}]"
            if not isinstance(item, dict):
                raise ScheduleError(f"{where}: expected an object")
            if item.get("index") != i:
                raise ScheduleError(f"{where}.index: expected {i}, got {item.get('index')!r}")
            if item.get("task") not in TASKS:
                raise ScheduleError(f"{where}.task: unknown {item.get('task')!r}")
            if item.get("behaviour") not in BEHAVIOURS:
                raise ScheduleError(f"{where}.behaviour: unknown {item.get('behaviour')!r}")
            rep = item.get("repetition")
            if not isinstance(rep, int) or isinstance(rep, bool) or rep < 1:
                raise ScheduleError(f"{where}.repetition: expected an integer >= 1, got {rep!r}")
            rounds.append(Round(i, item["task"], item["behaviour"], rep))
        return cls(scheme=data["scheme"], rounds=tuple(rounds))


def make_schedule(config: StudyConfig, participant_index: int, rng: np.random.Generator) -> Schedule:
    """The schedule of participant ``participant_index`` (0-based) under ``config.scheme``."""
    conditions = config.conditions
    n, reps = len(conditions), config.repetitions
    if config.scheme == "blocked":
        order = _blocked(n, reps, rng)
    elif config.scheme == "random":
        order = _random_no_repeat(n, reps, rng)
    elif config.scheme == "latin":
        rows = williams_rows(n)
        order = list(rows[participant_index % len(rows)]) * reps
    else:  # pragma: no cover - StudyConfig validation makes this unreachable
        raise ScheduleError(f"unknown scheme {config.scheme!r}")
    return _to_schedule(config.scheme, conditions, order)


def williams_rows(n: int) -> list[tuple[int, ...]]:
    """Rows of a Williams design over conditions 0..n-1: n rows for even n, 2n for odd n."""
    if n < 1:
        raise ScheduleError("a Latin square needs at least one condition")
    first = [0]
    lo, hi = 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [tuple((c + r) % n for c in first) for r in range(n)]
    if n % 2 == 1:
        rows += [tuple(reversed(row)) for row in rows]
    return rows


def _blocked(n: int, reps: int, rng: np.random.Generator) -> list[int]:
    order: list[int] = []
    for _ in range(reps):
        block = [int(c) for c in rng.permutation(n)]
        if order and n > 1 and block[0] == order[-1]:
            j = int(rng.integers(1, n))
            block[0], block[j] = block[j], block[0]
        order += block
    return order


def _random_no_repeat(n: int, reps: int, rng: np.random.Generator) -> list[int]:
    counts = [reps] * n
    if _completions(tuple(sorted(counts)), 0) == 0:
        raise ScheduleError(f"no order of {n} condition(s) x {reps} avoids back-to-back repeats")
    order: list[int] = []
    last = -1
    for _ in range(n * reps):
        weights = []
        for c in range(n):
            if c == last or counts[c] == 0:
                weights.append(0)
                continue
            counts[c] -= 1
            weights.append(_completions(_key(counts, c), counts[c]))
            counts[c] += 1
        c = _draw(rng, weights)
        order.append(c)
        counts[c] -= 1
        last = c
    return order


def _key(counts: Sequence[int], last: int) -> tuple[int, ...]:
    """Counts of the conditions other than ``last``, sorted (completions do not depend on labels)."""
    return tuple(sorted(v for i, v in enumerate(counts) if i != last))


@cache
def _completions(others: tuple[int, ...], last_count: int) -> int:
    """Orders of the remaining rounds whose first differs from the last placed condition.

    ``others``: sorted remaining counts of the other conditions; ``last_count``: remaining count of
    the condition just placed (it may come again, just not next).
    """
    if sum(others) + last_count == 0:
        return 1
    total = 0
    for i, v in enumerate(others):
        if v == 0 or (i > 0 and others[i - 1] == v):
            continue  # equal counts give equal terms: count each distinct value with its multiplicity
        multiplicity = others.count(v)
        rest = list(others[:i]) + list(others[i + 1 :]) + [last_count]
        total += multiplicity * _completions(tuple(sorted(rest)), v - 1)
    return total


def _draw(rng: np.random.Generator, weights: list[int]) -> int:
    """Index i with probability weights[i] / sum(weights): an exact integer draw below 2**62,
    float probabilities above (only for designs far larger than any study)."""
    total = sum(weights)
    if total < 2**62:
        k = int(rng.integers(0, total))
        for i, w in enumerate(weights):
            if k < w:
                return i
            k -= w
    p = np.array([w / total for w in weights])
    return int(rng.choice(len(weights), p=p / p.sum()))


def _to_schedule(scheme: Scheme, conditions: Sequence[Condition], order: Sequence[int]) -> Schedule:
    seen = [0] * len(conditions)
    rounds = []
    for i, c in enumerate(order):
        seen[c] += 1
        rounds.append(Round(i, conditions[c].task, conditions[c].behaviour, seen[c]))
    return Schedule(scheme=scheme, rounds=tuple(rounds))
