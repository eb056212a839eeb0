"""A stated response model for virtual participants: 1-9 answers from tendency, condition, outcome, noise.

The latent score of participant ``i`` for statement ``s`` after a round of task ``k`` under behaviour
``b``, with the round's outcome ``o``, is (all terms in scale points)::

    y* = baseline[s] + a_i + sign(b) * (effect[k, s] + e_iks) / 2
         - failure_penalty[s] * [o failed] - failed_attempt_penalty[s] * failed_attempts(o) + eps

- ``a_i ~ N(0, participant_sd^2)``: the participant's general tendency (lenient or strict rater),
  shared by every statement, task and round of that participant; it cancels in a paired comparison.
- ``sign(b) = +1`` for rigid, ``-1`` for compliant, so ``effect[k, s]`` is the expected rigid minus
  compliant difference of the latent score (positive: rigid rated higher, the paper's H1).
- ``e_iks ~ N(0, effect_sd^2)``: how much this participant's preference departs from the mean effect
  (a random slope; 0 by default).
- ``eps ~ N(0, noise_sd^2)``: round-to-round noise, independent per statement and round.
- The answer is ``y = clip(floor(y* + 0.5), scale_min, scale_max)`` (round half up, then clip), so
  the realised difference of the answers is smaller than ``effect`` near the ends of the scale.

Randomness only from an injected ``numpy.random.Generator``. :meth:`ResponseModel.participant` draws
``a_i`` and ``e_iks``; :meth:`ResponseModel.answer` draws ``eps`` for one round; :func:`simulate_answers`
draws whole studies at once (vectorised) from the same formula, for power and type-I-error checks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

BEHAVIOUR_SIGN = {"rigid": 1.0, "compliant": -1.0}

EffectSpec = float | Mapping[tuple[str, str], float] | Mapping[str, float]


@dataclass(frozen=True)
class VirtualParticipant:
    """Latent traits of one virtual participant: ``tendency`` and per (task, statement) effect
    deviations ``effect_dev``, both in scale points."""

    tendency: float
    effect_dev: Mapping[tuple[str, str], float] = field(default_factory=dict)


@dataclass(frozen=True)
class ResponseModel:
    """Parameters of the response model (module docs); every value in scale points.

    ``effect``: the rigid minus compliant difference; a number (every task and statement), or a
    mapping keyed by ``(task, statement)`` or by task alone (``{"h2r": 2.0}``); missing keys are 0.
    ``baseline``: a number or ``{statement: value}``; the latent mean of a successful round midway
    between the two behaviours. Penalties map statements to points (missing statements: 0).
    """

    effect: EffectSpec = 0.0
    baseline: float | Mapping[str, float] = 6.0
    participant_sd: float = 1.0
    effect_sd: float = 0.0
    noise_sd: float = 1.0
    failure_penalty: Mapping[str, float] = field(default_factory=lambda: {"S1": 1.5, "S2": 1.5, "S3": 0.5})
    failed_attempt_penalty: Mapping[str, float] = field(
        default_factory=lambda: {"S1": 0.5, "S2": 0.3, "S3": 0.0}
    )
    statements: tuple[str, ...] = ("S1", "S2", "S3")
    scale_min: int = 1
    scale_max: int = 9

    def __post_init__(self) -> None:
        for name in ("participant_sd", "effect_sd", "noise_sd"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"ResponseModel.{name}: expected a finite number >= 0, got {value!r}")
        if not self.scale_min < self.scale_max:
            raise ValueError(
                f"ResponseModel: scale_min ({self.scale_min}) must be < scale_max ({self.scale_max})"
            )
        if not self.statements:
            raise ValueError("ResponseModel.statements: expected at least one statement")

    # -- the terms of the model -------------------------------------------------------------------

    def effect_for(self, task: str, statement: str) -> float:
        """Expected rigid minus compliant difference of the latent score for (task, statement)."""
        if isinstance(self.effect, int | float):
            return float(self.effect)
        table: Mapping[Any, float] = self.effect
        if (task, statement) in table:
            return float(table[(task, statement)])
        return float(table.get(task, 0.0))

    def baseline_for(self, statement: str) -> float:
        """Latent mean of ``statement`` for a successful round, midway between the behaviours."""
        if isinstance(self.baseline, int | float):
            return float(self.baseline)
        return float(self.baseline.get(statement, 6.0))

    def outcome_penalty(self, statement: str, outcome: Mapping[str, Any] | None) -> float:
        """Points lost by ``statement`` after ``outcome`` (None or a success without retries: 0)."""
        if outcome is None:
            return 0.0
        failed = outcome.get("success") is False
        attempts = outcome.get("failed_attempts", 0)
        n_failed = attempts if isinstance(attempts, int) and not isinstance(attempts, bool) else 0
        return self.failure_penalty.get(statement, 0.0) * failed + self.failed_attempt_penalty.get(
            statement, 0.0
        ) * max(n_failed, 0)

    def to_answer(self, latent: NDArray[np.float64] | float) -> NDArray[np.int64]:
        """Latent score(s) -> answers: round half up, then clip to the scale."""
        y = np.floor(np.asarray(latent, dtype=float) + 0.5)
        return np.clip(y, self.scale_min, self.scale_max).astype(np.int64)

    # -- drawing ------------------------------------------------------------------------------------

    def participant(self, rng: np.random.Generator, tasks: Sequence[str]) -> VirtualParticipant:
        """Draw one participant's tendency and effect deviations for ``tasks`` x statements."""
        tendency = float(rng.normal(0.0, self.participant_sd)) if self.participant_sd > 0 else 0.0
        dev: dict[tuple[str, str], float] = {}
        if self.effect_sd > 0:
            for task in tasks:
                for s in self.statements:
                    dev[(task, s)] = float(rng.normal(0.0, self.effect_sd))
        return VirtualParticipant(tendency=tendency, effect_dev=dev)

    def latent(
        self,
        who: VirtualParticipant,
        task: str,
        behaviour: str,
        outcome: Mapping[str, Any] | None,
        noise: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        """The latent scores ``y*`` of one round (``noise``: eps per statement, default 0)."""
        sign = BEHAVIOUR_SIGN.get(behaviour)
        if sign is None:
            raise ValueError(f"behaviour: unknown {behaviour!r}; choose rigid or compliant")
        out = {}
        for s in self.statements:
            effect = self.effect_for(task, s) + who.effect_dev.get((task, s), 0.0)
            out[s] = (
                self.baseline_for(s)
                + who.tendency
                + sign * effect / 2.0
                - self.outcome_penalty(s, outcome)
                + (noise or {}).get(s, 0.0)
            )
        return out

    def answer(
        self,
        rng: np.random.Generator,
        who: VirtualParticipant,
        task: str,
        behaviour: str,
        outcome: Mapping[str, Any] | None = None,
    ) -> dict[str, int]:
        """The answers ``{statement: int}`` of one round (draws the noise from ``rng``)."""
        noise = {
            s: float(rng.normal(0.0, self.noise_sd)) if self.noise_sd > 0 else 0.0 for s in self.statements
        }
        latent = self.latent(who, task, behaviour, outcome, noise)
        return {s: int(self.to_answer(v)) for s, v in latent.items()}


def simulate_answers(
    model: ResponseModel,
    rng: np.random.Generator,
    n_studies: int,
    n_participants: int,
    tasks: Sequence[str] = ("r2h", "h2r", "collab"),
    behaviours: Sequence[str] = ("rigid", "compliant"),
    repetitions: int = 2,
    failed: NDArray[np.bool_] | None = None,
) -> NDArray[np.int64]:
    """Answers of whole studies at once: an int array of shape
    ``(n_studies, n_participants, len(tasks), len(behaviours), repetitions, len(model.statements))``.

    ``failed`` (broadcastable to the first five axes): rounds that failed (the failure penalty
    applies; failed attempts are not modelled here). Same formula as :meth:`ResponseModel.answer`.
    """
    if n_studies < 1 or n_participants < 1 or repetitions < 1:
        raise ValueError("n_studies, n_participants and repetitions must be >= 1")
    n_t, n_b, n_s = len(tasks), len(behaviours), len(model.statements)
    sign = np.array([BEHAVIOUR_SIGN[b] for b in behaviours])[:, None, None]  # (B, 1, 1)
    effect = np.array([[model.effect_for(t, s) for s in model.statements] for t in tasks])  # (T, S)
    base = np.array([model.baseline_for(s) for s in model.statements])  # (S,)
    penalty = np.array([model.failure_penalty.get(s, 0.0) for s in model.statements])
    shape_p = (n_studies, n_participants)
    tendency = (
        rng.normal(0.0, model.participant_sd, shape_p) if model.participant_sd > 0 else np.zeros(shape_p)
    )
    dev = (
        rng.normal(0.0, model.effect_sd, (*shape_p, n_t, n_s))
        if model.effect_sd > 0
        else np.zeros((*shape_p, n_t, n_s))
    )
    full = (*shape_p, n_t, n_b, repetitions, n_s)
    noise = rng.normal(0.0, model.noise_sd, full) if model.noise_sd > 0 else np.zeros(full)
    latent = (
        base
        + tendency[:, :, None, None, None, None]
        + sign * ((effect + dev)[:, :, :, None, None, :]) / 2.0
        + noise
    )
    if failed is not None:
        latent = latent - np.broadcast_to(np.asarray(failed, bool), full[:-1])[..., None] * penalty
    return model.to_answer(latent)
