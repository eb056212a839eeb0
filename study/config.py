"""Study definition: which tasks and behaviours, how many repetitions, which schedule and questionnaire.

A study is a frozen :class:`StudyConfig`, loaded from TOML with :func:`load_study` or taken from
:data:`DEFAULT_STUDY` (the paper's design: 3 tasks x 2 behaviours x 2 repetitions = 12 rounds after
10 minutes of free practice). File format (all keys top level; unknown keys are errors)::

    name = "handover-microgravity"       # [A-Za-z0-9_-]{1,64}; also the folder under data/studies/
    tasks = ["r2h", "h2r", "collab"]     # non-empty subset, no duplicates; order fixes condition order
    behaviours = ["rigid", "compliant"]  # non-empty subset, no duplicates
    repetitions = 2                      # >= 1, optional (default 2)
    practice_s = 600                     # seconds of free practice before round 0, optional (600)
    scheme = "random"                    # "blocked" | "random" | "latin"
    questionnaire = "handover.toml"      # a file name under questionnaires/
    seed = 1234                          # base seed, integer 0 .. 2**63-1

Seed policy: participant ``index`` (0, 1, 2, ... in creation order, stored in session.json) gets
``participant_seed(index) = SeedSequence([seed, index]).generate_state(1)[0]`` (numpy's
``SeedSequence``, a uint32). The index, not the id, so that the Latin-square row (``index mod n``) and
the seed come from the same number; the seed and the generated schedule are both stored.

Every invalid value raises :class:`StudyConfigError` at load time, with the file and field in the
message, e.g. ``study.toml: scheme: unknown 'latinn'; choose one of blocked, random, latin``.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast, get_args

import numpy as np

Task = Literal["r2h", "h2r", "collab"]
Behaviour = Literal["rigid", "compliant"]
Scheme = Literal["blocked", "random", "latin"]

TASKS: tuple[Task, ...] = get_args(Task)
BEHAVIOURS: tuple[Behaviour, ...] = get_args(Behaviour)
SCHEMES: tuple[Scheme, ...] = get_args(Scheme)

#: Repository folder holding the questionnaire definitions (``questionnaires/*.toml``).
QUESTIONNAIRES_DIR = Path(__file__).resolve().parent.parent / "questionnaires"
#: The committed example study file; loading it gives :data:`DEFAULT_STUDY`.
DEFAULT_STUDY_FILE = Path(__file__).resolve().parent / "default_study.toml"

_IDENTIFIER_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_MAX_SEED = 2**63 - 1


class StudyConfigError(ValueError):
    """An invalid study definition; the message starts with ``<file>: <field>:``."""


def identifier_problem(value: object) -> str | None:
    """Why ``value`` is not a safe folder name (study or participant id), or None when it is.

    Allowed: 1 to 64 characters from ``[A-Za-z0-9_-]`` (so no slashes, dots or ``..``).
    """
    if not isinstance(value, str):
        return f"expected a string, got {type(value).__name__}"
    if value == "":
        return "must not be empty"
    if len(value) > 64:
        return f"too long ({len(value)} characters, at most 64)"
    if _IDENTIFIER_RE.fullmatch(value) is None:
        bad = sorted({c for c in value if not (c.isascii() and (c.isalnum() or c in "_-"))})
        return f"{value!r} contains {''.join(bad)!r}; use only letters, digits, '_' and '-'"
    return None


@dataclass(frozen=True)
class Condition:
    """One experimental condition: a task under a controller behaviour."""

    task: Task
    behaviour: Behaviour

    def __str__(self) -> str:
        return f"{self.task}/{self.behaviour}"


@dataclass(frozen=True)
class StudyConfig:
    """A study design. ``practice_s`` in seconds; ``seed`` is the base seed of the seed policy."""

    name: str
    tasks: tuple[Task, ...]
    behaviours: tuple[Behaviour, ...]
    scheme: Scheme
    questionnaire: str
    seed: int
    repetitions: int = 2
    practice_s: float = 600.0

    @property
    def conditions(self) -> tuple[Condition, ...]:
        """All (task, behaviour) pairs, task-major in the order the file lists them."""
        return tuple(Condition(t, b) for t in self.tasks for b in self.behaviours)

    @property
    def n_rounds(self) -> int:
        """Rounds per participant: conditions x repetitions."""
        return len(self.conditions) * self.repetitions

    def participant_seed(self, index: int) -> int:
        """The seed of participant ``index`` (0-based creation order): a uint32, see module docs."""
        if index < 0:
            raise ValueError(f"participant index must be >= 0, got {index}")
        return int(np.random.SeedSequence([self.seed, index]).generate_state(1)[0])

    def questionnaire_path(self, questionnaires_dir: Path | None = None) -> Path:
        """Where the questionnaire file lives (default folder: the repository's questionnaires/)."""
        return (questionnaires_dir or QUESTIONNAIRES_DIR) / self.questionnaire

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/TOML types, the same keys as the file; ``from_dict(to_dict())`` round-trips."""
        return {
            "name": self.name,
            "tasks": list(self.tasks),
            "behaviours": list(self.behaviours),
            "repetitions": self.repetitions,
            "practice_s": self.practice_s,
            "scheme": self.scheme,
            "questionnaire": self.questionnaire,
            "seed": self.seed,
        }

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str = "<study>", questionnaires_dir: Path | None = None
    ) -> StudyConfig:
        """Validate ``data`` (the parsed file); errors are prefixed with ``source``.

        With ``questionnaires_dir`` given, the questionnaire file must exist there.
        """
        return _parse(data, source, questionnaires_dir)


def load_study(path: str | Path, questionnaires_dir: Path | None = QUESTIONNAIRES_DIR) -> StudyConfig:
    """Load and validate a study TOML file; the questionnaire must exist in ``questionnaires_dir``
    (pass None to skip that check)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise StudyConfigError(f"{path.name}: cannot read: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyConfigError(f"{path.name}: not valid TOML: {exc}") from exc
    return _parse(data, path.name, questionnaires_dir)


_REQUIRED = ("name", "tasks", "behaviours", "scheme", "questionnaire", "seed")
_OPTIONAL = ("repetitions", "practice_s")


def _parse(data: dict[str, Any], source: str, questionnaires_dir: Path | None) -> StudyConfig:
    def fail(field: str, why: str) -> StudyConfigError:
        return StudyConfigError(f"{source}: {field}: {why}")

    unknown = sorted(set(data) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise fail(unknown[0], f"unknown field; known fields are {', '.join(_REQUIRED + _OPTIONAL)}")
    for key in _REQUIRED:
        if key not in data:
            raise fail(key, "missing")

    name = data["name"]
    problem = identifier_problem(name)
    if problem:
        raise fail("name", problem)

    tasks = _subset(data["tasks"], TASKS, "tasks", fail)
    behaviours = _subset(data["behaviours"], BEHAVIOURS, "behaviours", fail)

    scheme = data["scheme"]
    if not isinstance(scheme, str):
        raise fail("scheme", f"expected a string, got {type(scheme).__name__}")
    if scheme not in SCHEMES:
        raise fail("scheme", f"unknown {scheme!r}; choose one of {', '.join(SCHEMES)}")

    repetitions = data.get("repetitions", 2)
    if not _is_int(repetitions) or repetitions < 1:
        raise fail("repetitions", f"expected an integer >= 1, got {repetitions!r}")

    practice_s = data.get("practice_s", 600.0)
    if not (_is_int(practice_s) or isinstance(practice_s, float)):
        raise fail("practice_s", f"expected a number of seconds, got {practice_s!r}")
    if not math.isfinite(practice_s) or practice_s < 0:
        raise fail("practice_s", f"expected a finite number of seconds >= 0, got {practice_s!r}")

    questionnaire = data["questionnaire"]
    if not isinstance(questionnaire, str) or not questionnaire:
        raise fail("questionnaire", f"expected a file name, got {questionnaire!r}")
    if "/" in questionnaire or "\\" in questionnaire or questionnaire.startswith("."):
        raise fail("questionnaire", f"{questionnaire!r} must be a plain file name under questionnaires/")
    if not questionnaire.endswith(".toml"):
        raise fail("questionnaire", f"{questionnaire!r} must be a .toml file")
    if questionnaires_dir is not None and not (questionnaires_dir / questionnaire).is_file():
        raise fail("questionnaire", f"{questionnaire!r} not found in {questionnaires_dir}")

    seed = data["seed"]
    if not _is_int(seed) or not 0 <= seed <= _MAX_SEED:
        raise fail("seed", f"expected an integer in 0 .. 2**63-1, got {seed!r}")

    n_conditions = len(tasks) * len(behaviours)
    if scheme == "random" and n_conditions == 1 and repetitions > 1:
        raise fail(
            "scheme",
            "'random' never repeats a condition back to back, impossible with one condition "
            f"and {repetitions} repetitions; use 'blocked'",
        )

    return StudyConfig(
        name=name,
        tasks=cast(tuple[Task, ...], tasks),
        behaviours=cast(tuple[Behaviour, ...], behaviours),
        scheme=cast(Scheme, scheme),
        questionnaire=questionnaire,
        seed=seed,
        repetitions=repetitions,
        practice_s=float(practice_s),
    )


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _subset(
    value: object, allowed: tuple[str, ...], field: str, fail: Callable[[str, str], StudyConfigError]
) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise fail(field, f"expected a non-empty list drawn from {', '.join(allowed)}, got {value!r}")
    seen: list[str] = []
    for i, item in enumerate(value):
        if not isinstance(item, str) or item not in allowed:
            raise fail(f"{field}[{i}]", f"unknown {item!r}; choose from {', '.join(allowed)}")
        if item in seen:
            raise fail(f"{field}[{i}]", f"duplicate {item!r}")
        seen.append(item)
    return tuple(seen)


#: The paper's study (section 4): 3 tasks x 2 behaviours x 2 repetitions = 12 rounds, 10 min practice,
#: randomized order with no condition twice in a row. Equal to ``load_study(DEFAULT_STUDY_FILE)``.
DEFAULT_STUDY = StudyConfig(
    name="handover-microgravity",
    tasks=TASKS,
    behaviours=BEHAVIOURS,
    scheme="random",
    questionnaire="handover.toml",
    seed=1234,
    repetitions=2,
    practice_s=600.0,
)
