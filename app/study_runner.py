"""Runs a participant's scheduled rounds headless with virtual participants, and whole simulated studies.

One round (:func:`run_round`), in this order, so that nothing is acknowledged before it is durable:

1. ``attempt = participant.begin_round(k)`` (a new attempt; an interrupted one keeps its file);
2. a :class:`~study.recorder.RoundRecorder` at ``attempt.mcap_path`` with the round's meta:
   participant, round_index, attempt, task, behaviour, seed (the round's hand seed), participant_seed,
   hand (the virtual participant's parameters), config (``HandoverConfig.to_dict()``);
3. a :class:`~app.handover.runner.RoundRunner` driven by a reactive
   :class:`~app.handover.participant.VirtualParticipant`, optionally paced against the wall clock;
4. the recorder is closed (summary, index, fsync): the file is complete before the store hears of it;
5. ``participant.record_outcome(k, attempt, outcome)``;
6. answers from the stated response model (:mod:`study.response_model`), then
   ``participant.submit_answers(k, answers)`` (fsynced before it returns).

``/answers`` is not written into the round's MCAP: the recorder is closed before the outcome is
stored (step 4), so a round file never holds answers the store did not acknowledge and a crash
after the round never leaves a finished round without its footer. ``answers.jsonl`` is the one
authoritative copy of the answers (the CSV export and the analysis read it).

Resume: :func:`run_participant` starts at ``participant.next_round()`` (the first round without
answers), so a run killed at any moment continues where it stopped; a round killed midway is run
again as a new attempt (``round-<k>.a<n>.mcap``) and the killed attempt's file stays on disk for
:func:`study.recorder.salvage`.

Seeds (all from the participant's seed ``s`` in session.json, numpy ``SeedSequence``):

- hand parameters of the person (reaction, speeds, pull distance, grasp offset, closing time):
  ``ParticipantParams.sample(default_rng(SeedSequence([s, HAND_STREAM])))``, one draw per participant;
- the round's hand seed (tremor): ``round_seed(s, k) = SeedSequence([s, HAND_STREAM, k])`` (a uint32),
  so a re-run attempt of round k replays the same hand;
- the rater's tendency: ``SeedSequence([s, ANSWER_STREAM])``; the round's answer noise:
  ``SeedSequence([s, ANSWER_STREAM, k])``.

Pacing: ``pace`` is wall seconds per simulated second: 0 runs as fast as possible, 1.0 in real time,
0.2 five times faster than real time (the kill test uses it to hit a round in its middle).

Simulated studies (:func:`simulate_study`) create the participants ``P01 .. PNN`` in the parent
(index = creation order, deterministic), then run whole participants in worker processes
(``ProcessPoolExecutor``; see :func:`start_method_for`); the parent draws a progress bar from the answers
files on disk. The result is a study folder that export and analysis read like a real one.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import IO, Any, Literal, cast

import numpy as np

from app.handover.config import TASKS, HandoverConfig, Task, load_config
from app.handover.participant import ParticipantParams, Variant, VirtualParticipant
from app.handover.runner import HandDriver, RoundRunner, virtual_driver
from study.config import DEFAULT_STUDY, StudyConfig, identifier_problem, load_study
from study.questionnaire import Questionnaire
from study.recorder import RoundRecorder
from study.response_model import ResponseModel
from study.response_model import VirtualParticipant as Rater
from study.store import ANSWERS_FILE, SESSION_FILE, Participant, StudyStore, load_session, read_answers_file

#: SeedSequence stream tags (ASCII "hand" and "answ"): keep the hand and the answers independent.
HAND_STREAM = 0x68616E64
ANSWER_STREAM = 0x616E7377
#: Default rigid minus compliant effect of the response model, scale points (all tasks, statements).
DEFAULT_EFFECT = 1.0

Clock = Callable[[], float]
StartMethod = Literal["spawn", "forkserver", "fork"]


# -- seeds and the virtual person -------------------------------------------------------------------


def round_seed(participant_seed: int, round_index: int) -> int:
    """The hand seed of round ``round_index`` (a uint32), written into the round's meta as ``seed``."""
    return int(np.random.SeedSequence([participant_seed, HAND_STREAM, round_index]).generate_state(1)[0])


def hand_params(participant_seed: int, variant: Variant = "normal") -> ParticipantParams:
    """The virtual person's hand parameters: one draw per participant, the same in every round."""
    rng = np.random.default_rng(np.random.SeedSequence([participant_seed, HAND_STREAM]))
    return ParticipantParams.sample(rng, variant)


def response_model(
    questionnaire: Questionnaire, effect: float = DEFAULT_EFFECT, **kwargs: Any
) -> ResponseModel:
    """The stated response model for ``questionnaire`` (its statements and scale).

    ``effect``: rigid minus compliant difference of the latent score, scale points; ``kwargs`` go to
    :class:`~study.response_model.ResponseModel` (participant_sd, noise_sd, baseline, ...).
    """
    return ResponseModel(
        effect=effect,
        statements=questionnaire.statement_ids,
        scale_min=questionnaire.scale.min,
        scale_max=questionnaire.scale.max,
        **kwargs,
    )


def rater(model: ResponseModel, participant_seed: int, tasks: Sequence[str]) -> Rater:
    """The participant's latent rating traits (tendency, effect deviations), drawn once."""
    rng = np.random.default_rng(np.random.SeedSequence([participant_seed, ANSWER_STREAM]))
    return model.participant(rng, tasks)


def answers_for(
    model: ResponseModel,
    who: Rater,
    participant_seed: int,
    round_index: int,
    task: str,
    behaviour: str,
    outcome: Mapping[str, Any],
) -> dict[str, int]:
    """The answers of one round: deterministic in (seed, round, outcome)."""
    rng = np.random.default_rng(np.random.SeedSequence([participant_seed, ANSWER_STREAM, round_index]))
    return model.answer(rng, who, task, behaviour, outcome)


# -- one round ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Progress:
    """Where a running round is: sim time ``t_s`` reached and ``flushed_s``, the sim time before
    which every logged message has been handed to the OS (survives a kill of the process), seconds."""

    participant: str
    round_index: int
    attempt: int
    t_s: float
    flushed_s: float
    mcap_path: Path


@dataclass(frozen=True)
class RoundReport:
    """A finished round: its attempt, condition, outcome (the stored dict), answers, wall time (s)."""

    participant: str
    round_index: int
    attempt: int
    task: str
    behaviour: str
    mcap_path: Path
    outcome: dict[str, Any]
    answers: dict[str, int]
    wall_s: float


class _TrackedRecorder(RoundRecorder):
    """A RoundRecorder that remembers the last log time (integer ns, as the file holds it)."""

    last_ns = 0

    def log(self, channel: str, t_s: float, payload: Mapping[str, Any]) -> None:
        super().log(channel, t_s, payload)
        self.last_ns = max(self.last_ns, _ns(t_s))

    def flushed_s(self, interval_s: float) -> float:
        """Sim time (s) before which everything is in closed chunks: the writer closes a chunk when
        the first message at or after a whole ``interval_s`` boundary is logged."""
        interval_ns = _ns(interval_s)
        return (self.last_ns // interval_ns) * interval_ns / 1e9


def _ns(t_s: float) -> int:
    """Sim time in integer nanoseconds, rounded as the recorder rounds log times."""
    return round(t_s * 1e9)


def run_paced(
    runner: RoundRunner,
    driver: HandDriver,
    pace: float = 0.0,
    on_tick: Callable[[], None] | None = None,
    clock: Clock = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, Any]:
    """Run a round to its end, ``pace`` wall seconds per sim second (0: as fast as possible).

    Like :func:`app.handover.runner.run_headless`: the round is aborted past
    ``round_timeout_s + 1`` s of sim time. ``on_tick`` runs after every control period.
    """
    if not (math.isfinite(pace) and pace >= 0):
        raise ValueError(f"pace: expected a number >= 0 (wall s per sim s), got {pace!r}")
    limit = runner.cfg.round_timeout_s + 1.0
    t0 = clock()
    while not runner.finished and runner.world.t < limit:
        runner.tick(driver.frame(runner.view()))
        if pace > 0:
            ahead = t0 + pace * runner.world.t - clock()
            if ahead > 0.0005:
                sleep(ahead)
        if on_tick is not None:
            on_tick()
    if not runner.finished:
        runner.abort("time limit of the headless run")
    res = runner.result()
    assert res is not None
    return res


def run_round(
    participant: Participant,
    round_index: int,
    *,
    model: ResponseModel | None = None,
    cfg: HandoverConfig | None = None,
    pace: float = 0.0,
    variant: Variant = "normal",
    on_progress: Callable[[Progress], None] | None = None,
    progress_every_s: float = 1.0,
    clock: Clock = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> RoundReport:
    """Run round ``round_index`` (must be ``participant.next_round()``) as a new attempt, store its
    outcome and the response model's answers; see the module docs for the order of the steps.

    ``on_progress`` is called every ``progress_every_s`` of sim time (s) and at the round's end.
    """
    cfg = cfg or HandoverConfig()
    model = model or response_model(participant.questionnaire)
    sched = participant.schedule[round_index]
    task = cast(Task, sched.task)
    wall0 = clock()
    attempt = participant.begin_round(round_index)
    seed = round_seed(participant.seed, round_index)
    params = hand_params(participant.seed, variant)
    meta = {
        "participant": participant.id,
        "round_index": round_index,
        "attempt": attempt.attempt,
        "task": task,
        "behaviour": sched.behaviour,
        "repetition": sched.repetition,
        "seed": seed,
        "participant_seed": participant.seed,
        "hand": {"source": f"virtual:{variant}", **asdict(params)},
        "config": cfg.to_dict(),
    }
    vp = VirtualParticipant(task, params, rng=np.random.default_rng(seed))
    hp, hq, _ = vp.start_pose()
    flush_interval_s = 1.0
    recorder = _TrackedRecorder(attempt.mcap_path, meta, flush_interval_s=flush_interval_s)
    try:
        runner = RoundRunner(task, sched.behaviour, cfg=cfg, recorder=recorder, hand_start=(hp, hq))
        on_tick = None
        if on_progress is not None:
            every = progress_every_s if progress_every_s > 0 else math.inf
            next_report = [every]

            def on_tick() -> None:
                t = _ns(runner.world.t) / 1e9
                if t + 1e-9 >= next_report[0]:
                    next_report[0] = (math.floor(t / every + 1e-9) + 1) * every
                    flushed = recorder.flushed_s(flush_interval_s)
                    on_progress(
                        Progress(participant.id, round_index, attempt.attempt, t, flushed, attempt.mcap_path)
                    )

        outcome = run_paced(runner, virtual_driver(task, runner, vp), pace, on_tick, clock, sleep)
    finally:
        recorder.close()
    if on_progress is not None:
        t_end = float(outcome["duration_s"])
        on_progress(Progress(participant.id, round_index, attempt.attempt, t_end, t_end, attempt.mcap_path))
    participant.record_outcome(round_index, attempt.attempt, outcome)
    scheduled = {r.task for r in participant.schedule.rounds}
    who = rater(model, participant.seed, [t for t in TASKS if t in scheduled])
    answers = answers_for(model, who, participant.seed, round_index, task, sched.behaviour, outcome)
    participant.submit_answers(round_index, answers)
    return RoundReport(
        participant.id,
        round_index,
        attempt.attempt,
        task,
        sched.behaviour,
        attempt.mcap_path,
        outcome,
        answers,
        clock() - wall0,
    )


def run_participant(
    participant: Participant,
    *,
    max_rounds: int | None = None,
    on_round: Callable[[RoundReport], None] | None = None,
    **round_kwargs: Any,
) -> list[RoundReport]:
    """Run the participant's remaining rounds (from ``next_round()``), at most ``max_rounds`` of them.

    ``round_kwargs`` go to :func:`run_round` (model, cfg, pace, variant, on_progress, ...);
    ``on_round`` sees every finished round. Returns the rounds run by this call.
    """
    if max_rounds is not None and max_rounds < 0:
        raise ValueError(f"rounds: expected a number >= 0, got {max_rounds}")
    done: list[RoundReport] = []
    while max_rounds is None or len(done) < max_rounds:
        k = participant.next_round()
        if k is None:
            break
        rep = run_round(participant, k, **round_kwargs)
        done.append(rep)
        if on_round is not None:
            on_round(rep)
    return done


# -- study folders ------------------------------------------------------------------------------------


def study_config_for(
    study_dir: str | Path, study_file: str | Path | None = None, seed: int | None = None
) -> StudyConfig:
    """The study design to run in ``study_dir`` (``<root>/<name>``; the folder's name is the study's).

    From ``study_file`` when given, else from the participants already in the folder, else
    :data:`~study.config.DEFAULT_STUDY`; ``name`` becomes the folder's name and ``seed`` replaces
    the base seed. A design that differs from the one the folder's participants were run with is
    refused (ValueError): one folder, one study.
    """
    study_dir = Path(study_dir)
    problem = identifier_problem(study_dir.name)
    if problem:
        raise ValueError(f"study folder {str(study_dir)!r}: its name is the study's name and {problem}")
    existing = _existing_config(study_dir)
    cfg = load_study(study_file) if study_file is not None else existing or DEFAULT_STUDY
    cfg = replace(cfg, name=study_dir.name)
    if seed is not None:
        cfg = replace(cfg, seed=seed)
    if existing is not None and replace(existing, name=cfg.name) != cfg:
        old, new = replace(existing, name=cfg.name).to_dict(), cfg.to_dict()
        diff = ", ".join(f"{k}: {old[k]!r} -> {new[k]!r}" for k in old if old[k] != new[k])
        raise ValueError(f"{study_dir}: holds participants of another study design ({diff})")
    return cfg


def _existing_config(study_dir: Path) -> StudyConfig | None:
    if not study_dir.is_dir():
        return None
    for pdir in sorted(study_dir.iterdir()):
        if (pdir / SESSION_FILE).is_file():
            session = load_session(pdir / SESSION_FILE)
            return StudyConfig.from_dict(session["config"], f"{pdir / SESSION_FILE}: config")
    return None


def round_config(path: str | Path | None) -> HandoverConfig | None:
    """The round configuration from a TOML file (``HandoverConfig`` fields), None for no file."""
    return None if path is None else load_config(Path(path))


def open_store(study_dir: str | Path, config: StudyConfig) -> StudyStore:
    """The store of ``study_dir`` (its parent is the store's root, ``config.name`` its name)."""
    study_dir = Path(study_dir)
    if config.name != study_dir.name:
        raise ValueError(f"study name {config.name!r} is not the folder's name {study_dir.name!r}")
    return StudyStore(study_dir.parent, config)


def open_or_create(store: StudyStore, participant_id: str) -> tuple[Participant, bool]:
    """Open ``participant_id`` (locked), creating it when new; returns (participant, created)."""
    if (store.study_dir / participant_id / SESSION_FILE).is_file():
        return store.open_participant(participant_id), False
    return store.create_participant(participant_id), True


def answered_rounds(study_dir: str | Path) -> int:
    """Answered rounds in the whole study folder (distinct rounds in every answers.jsonl)."""
    n = 0
    for answers in Path(study_dir).glob(f"*/{ANSWERS_FILE}"):
        lines, _ = read_answers_file(answers)
        n += len({a.round_index for a in lines})
    return n


# -- simulated studies --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SimulationReport:
    """A simulated study: its folder, participants, rounds run and succeeded, wall time (s)."""

    study_dir: Path
    participants: list[str]
    rounds_total: int
    rounds_run: int
    successes: int
    wall_s: float
    jobs: int
    per_participant: dict[str, list[dict[str, Any]]] = field(default_factory=dict)


def participant_ids(n: int) -> list[str]:
    """``P01 .. PNN`` (two digits at least, zero-padded to the width of ``n``)."""
    width = max(2, len(str(n)))
    return [f"P{i:0{width}d}" for i in range(1, n + 1)]


def _participant_job(
    study_dir: str,
    config: dict[str, Any],
    participant_id: str,
    effect: float,
    pace: float,
    cfg: HandoverConfig | None,
) -> list[dict[str, Any]]:
    """Worker: run every remaining round of one participant; returns a summary per round."""
    study = StudyConfig.from_dict(config, "simulate-study")
    store = open_store(study_dir, study)
    with store.open_participant(participant_id) as p:
        reps = run_participant(p, model=response_model(p.questionnaire, effect), cfg=cfg, pace=pace)
    return [
        {
            "round": r.round_index,
            "attempt": r.attempt,
            "success": r.outcome["success"],
            "reason": r.outcome["reason"],
            "duration_s": r.outcome["duration_s"],
            "wall_s": r.wall_s,
        }
        for r in reps
    ]


class ProgressBar:
    """A one-line text bar on a stream: ``\\r[#####-----] 5/12 rounds  6.1 s``."""

    def __init__(self, total: int, stream: IO[str] | None = None, width: int = 30, what: str = "rounds"):
        self.total, self.stream, self.width, self.what = total, stream, width, what
        self.t0 = time.monotonic()
        self._last: int | None = None

    def update(self, done: int, force: bool = False) -> None:
        """Redraw when ``done`` changed (or ``force``)."""
        if self.stream is None or (done == self._last and not force):
            return
        self._last = done
        filled = self.width if self.total == 0 else round(self.width * min(done, self.total) / self.total)
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(f"\r[{bar}] {done}/{self.total} {self.what}  {time.monotonic() - self.t0:.1f} s")
        self.stream.flush()

    def close(self) -> None:
        """End the bar's line."""
        if self.stream is not None:
            self.stream.write("\n")
            self.stream.flush()


def start_method_for() -> StartMethod:
    """``fork`` where it is available and this process runs a single thread (the CLI), else ``spawn``.

    A forked worker reuses the modules this process already imported (MuJoCo, Pinocchio, numba:
    ~1 s of CPU per worker saved), but forking a process with other threads can copy a lock
    another thread holds; spawn starts clean interpreters and is safe anywhere. Participant locks
    are never held across the fork: the parent closes every participant before the pool starts.
    """
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def simulate_study(
    study_dir: str | Path,
    n_participants: int,
    *,
    jobs: int = 1,
    study_file: str | Path | None = None,
    effect: float = DEFAULT_EFFECT,
    seed: int | None = None,
    pace: float = 0.0,
    cfg: HandoverConfig | None = None,
    progress: IO[str] | None = sys.stderr,
    start_method: StartMethod | None = None,
) -> SimulationReport:
    """The whole protocol headless: ``n_participants`` virtual participants ``P01..``, every round.

    Participants already in the folder are resumed (their remaining rounds run). ``jobs`` worker
    processes each run whole participants (``jobs = 1`` runs them in this process). ``effect``:
    rigid minus compliant effect of the response model (scale points); ``seed`` replaces the study's
    base seed; ``pace``: wall s per sim s (0 = as fast as possible). The progress bar (on
    ``progress``; None = none) counts answered rounds on disk. ``start_method``: of the worker
    processes, default :func:`start_method_for`.
    """
    if n_participants < 1:
        raise ValueError(f"participants: expected at least 1, got {n_participants}")
    if jobs < 1:
        raise ValueError(f"jobs: expected at least 1, got {jobs}")
    if not math.isfinite(effect):
        raise ValueError(f"effect: expected a finite number of scale points, got {effect!r}")
    study_dir = Path(study_dir)
    config = study_config_for(study_dir, study_file, seed)
    store = open_store(study_dir, config)
    ids = participant_ids(n_participants)
    for i, pid in enumerate(ids):
        if not (store.study_dir / pid / SESSION_FILE).is_file():
            store.create_participant(pid, index=i if i not in _used(store) else None).close()
    total = n_participants * config.n_rounds
    bar = ProgressBar(total, progress)
    per: dict[str, list[dict[str, Any]]] = {}
    t0 = time.monotonic()
    bar.update(answered_rounds(study_dir), force=True)
    if jobs == 1:
        for pid in ids:
            with store.open_participant(pid) as p:
                reps = run_participant(
                    p,
                    model=response_model(p.questionnaire, effect),
                    cfg=cfg,
                    pace=pace,
                    on_round=lambda _r: bar.update(answered_rounds(study_dir)),
                )
            per[pid] = [
                {"round": r.round_index, "attempt": r.attempt, "success": r.outcome["success"]} for r in reps
            ]
    else:
        ctx = multiprocessing.get_context(start_method or start_method_for())
        with cf.ProcessPoolExecutor(max_workers=min(jobs, n_participants), mp_context=ctx) as pool:
            futures = {
                pool.submit(_participant_job, str(study_dir), config.to_dict(), pid, effect, pace, cfg): pid
                for pid in ids
            }
            pending = set(futures)
            try:
                while pending:
                    finished, pending = cf.wait(pending, timeout=0.25, return_when=cf.FIRST_COMPLETED)
                    for fut in finished:
                        try:
                            per[futures[fut]] = fut.result()
                        except Exception as exc:
                            raise RuntimeError(f"participant {futures[fut]}: {exc}") from exc
                    bar.update(answered_rounds(study_dir))
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
    bar.update(answered_rounds(study_dir), force=True)
    bar.close()
    rounds = [r for pid in ids for r in per.get(pid, [])]
    return SimulationReport(
        study_dir=study_dir,
        participants=ids,
        rounds_total=total,
        rounds_run=len(rounds),
        successes=sum(bool(r["success"]) for r in rounds),
        wall_s=time.monotonic() - t0,
        jobs=jobs,
        per_participant=per,
    )


def _used(store: StudyStore) -> set[int]:
    used = set()
    for pid in store.participants():
        used.add(int(json.loads((store.study_dir / pid / SESSION_FILE).read_text("utf-8"))["index"]))
    return used
