"""The ``handover`` command. Subcommands import their modules lazily so ``--help`` stays fast."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from study.mcapchunks import ChunkLimit


class CliError(Exception):
    """An error to report to the user in one line, with exit status 2."""


#: Bounds of the command line's numbers (each checked before anything starts).
MAX_PACE = 100.0  # wall s per sim s
MAX_EFFECT = 8.0  # scale points: the whole 1-9 scale
MAX_PARTICIPANTS = 9999
MAX_JOBS = 64


def _check_number(option: str, value: float, lo: float, hi: float, unit: str) -> None:
    if not lo <= value <= hi:  # NaN fails too
        raise CliError(f"{option}: expected {lo:g} to {hi:g} ({unit}), got {value}")


def _validate_impedance(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from app.control.validation import (
        CASES,
        ValidationConfig,
        plot_grid,
        plot_thrusters,
        run_suite,
        summary_lines,
        thruster_lines,
        thruster_runs,
        write_csv,
        write_summary_csv,
    )
    from app.handover.config import HandoverConfig

    behaviors = ["rigid", "compliant"] if args.behavior == "both" else [args.behavior]
    cases = list(CASES) if args.cases == "all" else [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown or not cases:
        raise CliError(
            f"--cases: unknown {', '.join(unknown) or '(none)'}; choose all or some of {', '.join(CASES)}"
        )
    study_dt = HandoverConfig().control_dt_s
    try:
        base = ValidationConfig(
            mode=args.mode,
            actuation=args.actuation,
            force_n=args.force,
            torque_nm=args.torque,
            t_on_s=args.t_on,
            t_off_s=args.t_off,
            duration_s=args.duration,
        )
        dts = {"study": [study_dt], "physics": [base.physics_dt_s], "both": [base.physics_dt_s, study_dt]}
        control_dts = dts[args.rate]
        for dt in control_dts:
            replace(base, control_dt_s=dt)  # every rate checked before anything runs
    except ValueError as exc:
        raise CliError(str(exc)) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = run_suite(behaviors, cases, control_dts, base)
    print("\n".join(summary_lines(results)))
    tag = f"{args.mode}-{args.actuation}"
    write_csv(results, out / f"validate-{tag}.csv")
    write_summary_csv(results, out / f"validate-{tag}-summary.csv")
    written = [out / f"validate-{tag}.csv", out / f"validate-{tag}-summary.csv"]
    for dt in control_dts:
        at = [r for r in results if abs(r.cfg.control_dt_s - dt) < 1e-12]
        hz = f"{1 / dt:g}hz"
        if all(any(r.cfg.case == c for r in at) for c in CASES[:6]):
            plot_grid(at, "axes", out / f"validate-axes-{tag}-{hz}")
            written.append(out / f"validate-axes-{tag}-{hz}.png")
        if any(r.cfg.case == "oblique" for r in at):
            plot_grid(at, "oblique", out / f"validate-oblique-{tag}-{hz}")
            written.append(out / f"validate-oblique-{tag}-{hz}.png")
    if args.actuation == "astrobee":
        # the thruster-limited case: the push as given, and one they can hold (half their limit on x)
        dt = control_dts[-1]
        pushed, held = thruster_runs(results, base, behaviors[0], dt)
        m = held.metrics
        print(
            f"astrobee thrusters, {behaviors[0]}, {held.cfg.describe()} (half the thrusters' limit on x): "
            f"paper eq. {100 * m['rel_paper_x']:.3g} %, force-only {100 * m['rel_force_x']:.3g} %, "
            f"saturated {100 * m['saturated_fraction']:.1f} % of the steps, base drift "
            f"{1e3 * m['base_drift_m']:.3f} mm"
        )
        if pushed.metrics["saturated_fraction"] > 0 and pushed not in results:
            print("\n".join(thruster_lines([pushed])))
        stem = out / f"validate-thrusters-{args.mode}-{1 / dt:g}hz"
        plot_thrusters([pushed, held], stem)
        written.append(stem.with_suffix(".png"))
    for path in written:
        print(f"wrote {path}" + (" (+ .svg)" if path.suffix == ".png" else ""))
    return 0


def _replay(args: argparse.Namespace) -> int:
    from app.handover.config import HandoverConfig
    from app.handover.participant import VARIANTS, HandStart, ParticipantParams, default_hand_start
    from app.handover.runner import RoundRunner, run_headless
    from app.handover.tracks import TRACKS_DIR
    from app.session import ActivityContext, FeedDriver, HandDriver, VirtualDriver, round_meta
    from app.session.simulate import round_config
    from study import seeds

    cfg = round_config(args.config) or HandoverConfig()
    hand: str = args.hand
    driver: HandDriver
    if hand.startswith("virtual"):
        variant = hand.partition(":")[2] or "normal"
        if variant not in VARIANTS:
            raise CliError(
                f"--hand: unknown virtual participant {variant!r}; choose one of {', '.join(VARIANTS)}"
            )
        driver = VirtualDriver(ParticipantParams.sample(seeds.rng(args.seed), variant))
    else:
        from app.hand.sources import open_source

        path = Path(hand)
        if not path.exists() and (TRACKS_DIR / hand).exists():
            path = TRACKS_DIR / hand
        elif not path.exists() and (TRACKS_DIR / f"{hand}.jsonl").exists():
            path = TRACKS_DIR / f"{hand}.jsonl"
        driver = FeedDriver(open_source(str(path)), hand)
    start_of_task = default_hand_start(args.task)
    ctx = ActivityContext("round", args.task, 0, 1, int(args.seed), start_of_task)
    start: HandStart = driver.begin(ctx) or start_of_task
    recorder = None
    if args.log:
        from study.recorder import RoundRecorder

        meta = round_meta("replay", 0, 1, args.task, args.behavior, args.seed, cfg, driver.info())
        recorder = RoundRecorder(args.log, meta)
    try:
        runner = RoundRunner(
            args.task,
            args.behavior,
            cfg=cfg,
            recorder=recorder,
            hand_start=(start.p_world_palm, start.q_world_palm),
        )
        out = run_headless(runner, driver)
    finally:
        driver.close()
        if recorder is not None:
            recorder.close()
    print(f"task {args.task}, behavior {args.behavior}, hand {hand}")
    print(f"outcome: {'success' if out['success'] else 'failure'} ({out['reason']})")
    print(f"failed transfer attempts: {out['failed_attempts']}")
    print(f"duration: {out['duration_s']:.3f} s")
    print("phase timings (s):")
    tl = out["timeline"]
    for a, b in zip(tl, tl[1:] + [None], strict=False):
        end = b["t"] if b else out["duration_s"]
        print(f"  {a['t']:8.3f}  {a['phase']:<10} {a['state']:<18} {end - a['t']:7.3f} s")
    if args.log:
        print(f"log: {args.log}")
    return 0 if out["success"] or not args.check else 1


def _chunk_limit(args: argparse.Namespace) -> ChunkLimit:
    from study.mcapchunks import ChunkLimit

    try:
        return ChunkLimit.from_options(args.max_chunk_mb, args.max_chunk_ratio)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _salvage(args: argparse.Namespace) -> int:
    from study.recorder import salvage

    limit = _chunk_limit(args)
    dst = args.out or str(Path(args.file).with_suffix(".salvaged.mcap"))
    rep = salvage(args.file, dst, limit)
    last = "nothing" if rep.last_log_time_s is None else f"t = {rep.last_log_time_s:.3f} s"
    if rep.complete:
        state = "the file was complete"
    elif rep.stopped_by:
        state = f"stopped at: {rep.stopped_by}"
    else:
        state = f"{len(rep.refused)} chunk(s) refused"
    print(f"salvaged {rep.total} messages up to {last} into {dst} ({state})")
    for topic, n in sorted(rep.messages.items()):
        print(f"  {topic}: {n}")
    for line in rep.refused:
        print(f"handover salvage: error: {line}; skipped", file=sys.stderr)
    return 1 if rep.refused else 0


def _repair(args: argparse.Namespace) -> int:
    from study.store import repair_participant

    _check_participant_id(args.participant)
    rep = repair_participant(args.study_dir, args.participant)
    for line in rep.lines:
        print(line)
    if rep.removed:
        print(f"participant {rep.participant}: removed; it can be created again")
    else:
        where = "every round is done" if rep.next_round is None else f"next round {rep.next_round}"
        skipped = f", {rep.skipped} skipped" if rep.skipped else ""
        print(f"participant {rep.participant}: {rep.answered}/{rep.rounds} rounds answered{skipped}, {where}")
    return 0


def _print_notices(notices: list[str], but: str = "") -> None:
    """The store's notices (half-made participants it removed or found) on stderr."""
    for notice in notices:
        if notice != but:
            print(f"handover run-participant: notice: {notice}", file=sys.stderr)


def _check_study_folder_name(study_dir: Path) -> None:
    """A study folder's name is the study's name (``<root>/<study name>``)."""
    from study.config import identifier_problem

    problem = identifier_problem(study_dir.name)
    if problem:
        raise CliError(f"study folder: its name is the study's name, and {problem}")


def _check_participant_id(participant_id: str) -> None:
    from study.config import identifier_problem

    problem = identifier_problem(participant_id)
    if problem:
        raise CliError(f"participant id: {problem}")


def _export(args: argparse.Namespace) -> int:
    from study.export import export_csv

    rep = export_csv(args.study_dir, args.csv)
    print(f"{rep.rows} rows from {rep.participants} participants -> {rep.csv_path}")
    for w in rep.warnings:
        print(f"  warning: {w}")
    return 0


def _track(args: argparse.Namespace) -> int:
    from app.hand.cli import track_convert_command, track_info_command

    if args.track_command == "info":
        return track_info_command(args.source, as_json=args.json, config=args.config)
    return track_convert_command(args.source, args.out, config=args.config)


def _webcam(args: argparse.Namespace) -> int:
    from app.hand.cli import webcam_command

    return webcam_command(args.helper_args)


def _run_participant(args: argparse.Namespace) -> int:
    from app.session import Progress, RoundReport, response_model
    from app.session.simulate import (
        open_or_create,
        open_store,
        round_config,
        run_participant,
        study_config_for,
    )

    _check_number("--pace", args.pace, 0.0, MAX_PACE, "wall s per sim s")
    if args.rounds is not None and args.rounds < 0:
        raise CliError(f"--rounds: expected a number >= 0, got {args.rounds}")
    _check_number("--effect", args.effect, -MAX_EFFECT, MAX_EFFECT, "scale points")
    _check_number("--progress-every", args.progress_every, 0.0, 3600.0, "s of sim time")
    _check_participant_id(args.participant)
    cfg = round_config(args.config)
    study_dir = Path(args.study_dir)
    _check_study_folder_name(study_dir)
    study = study_config_for(study_dir, args.study)
    store = open_store(study_dir, study)
    try:
        p, created = open_or_create(store, args.participant)
    except Exception as exc:
        _print_notices(store.take_notices(), but=str(exc))  # the error itself is printed once
        raise
    _print_notices(store.take_notices())
    with p:
        for w in p.warnings:
            print(f"handover run-participant: warning: {w}", file=sys.stderr)
        k = p.next_round()
        total = len(p.schedule)
        state = "created" if created else "opened"
        where = "every round is answered" if k is None else f"next round {k}"
        print(
            f"participant {p.id} {state} (index {p.index}, seed {p.seed}): {total} rounds, {where}",
            flush=True,
        )

        def on_progress(pr: Progress) -> None:
            print(
                f"progress round={pr.round_index} attempt={pr.attempt} "
                f"t={pr.t_s:.3f} flushed={pr.flushed_s:.3f}",
                flush=True,
            )

        def on_round(r: RoundReport) -> None:
            o = r.outcome
            answers = " ".join(f"{s}={v}" for s, v in r.answers.items())
            print(
                f"round {r.round_index} attempt {r.attempt}: {r.task}/{r.behaviour} -> "
                f"{'success' if o['success'] else 'failure'} ({o['reason']}), {o['duration_s']:.2f} s sim, "
                f"{r.wall_s:.2f} s wall; answers {answers}; {r.mcap_path.name}",
                flush=True,
            )

        run_participant(
            p,
            max_rounds=args.rounds,
            model=response_model(p.questionnaire, args.effect),
            cfg=cfg,
            pace=args.pace,
            on_progress=on_progress if args.progress_every > 0 else None,
            progress_every_s=args.progress_every,
            on_round=on_round,
        )
        k = p.next_round()
        print(
            f"participant {p.id}: {len(p.answers())}/{total} rounds answered"
            + ("" if k is None else f", next round {k}"),
            flush=True,
        )
    return 0


def _engine(args: argparse.Namespace) -> Any:
    from app.session.engine import ray_available

    if args.engine == "ray" and not ray_available():
        raise CliError("--engine ray: Ray is not installed (pip install 'zerog-handover[ray]')")
    if args.address and args.engine == "local":
        raise CliError("--address: a Ray cluster's address needs --engine ray (or auto)")
    if args.address and not ray_available():
        raise CliError("--address: Ray is not installed (pip install 'zerog-handover[ray]')")
    return args.engine


def _sweep(args: argparse.Namespace) -> int:
    from app.session.sweep import SweepError, run_sweep

    if args.workers < 1:
        raise CliError(f"--workers: expected at least 1, got {args.workers}")
    engine = _engine(args)
    try:
        rep = run_sweep(
            args.sweep, args.out, engine=engine, workers=args.workers, address=args.address,
            progress=sys.stderr, log=lambda line: print(line, flush=True),
        )  # fmt: skip
    except SweepError as exc:
        raise CliError(str(exc)) from None
    print(f"summary: {rep.out_dir / 'summary.csv'} and {rep.out_dir / 'failure_rate.png'}")
    for r in rep.rows:
        settings = ", ".join(f"{k}={v}" for k, v in r.items() if k not in _SUMMARY_COLUMNS)
        print(
            f"  {r['cell']}: {settings}: {r['failed']}/{r['rounds']} failed (rigid "
            f"{r['failure_rate_rigid']:.2f}, compliant {r['failure_rate_compliant']:.2f})"
        )
    return 0


_SUMMARY_COLUMNS = {
    "cell", "rounds", "failed", "failure_rate", "failed_attempts", "mean_duration_s", "failure_reasons",
    *(f"failure_rate_{v}" for v in ("rigid", "compliant", "r2h", "h2r", "collab")),
}  # fmt: skip


def _simulate_study(args: argparse.Namespace) -> int:
    from app.session.simulate import answered_rounds, round_config, simulate_study

    _check_number("--pace", args.pace, 0.0, MAX_PACE, "wall s per sim s")
    _check_number("--effect", args.effect, -MAX_EFFECT, MAX_EFFECT, "scale points")
    if not 1 <= args.participants <= MAX_PARTICIPANTS:
        raise CliError(f"--participants: expected 1 to {MAX_PARTICIPANTS}, got {args.participants}")
    if not 1 <= args.jobs <= MAX_JOBS:
        raise CliError(f"--jobs: expected 1 to {MAX_JOBS} worker processes, got {args.jobs}")
    _check_study_folder_name(Path(args.out))
    rep = simulate_study(
        args.out,
        args.participants,
        jobs=args.jobs,
        study_file=args.study,
        effect=args.effect,
        seed=args.seed,
        pace=args.pace,
        cfg=round_config(args.config),
        progress=sys.stderr,
        engine=_engine(args),
        address=args.address,
    )
    print(
        f"{len(rep.participants)} participants: {rep.rounds_run} rounds run ({rep.successes} successful) "
        f"in {rep.wall_s:.1f} s with {rep.jobs} job{'s' if rep.jobs > 1 else ''}"
    )
    print(
        f"study folder: {rep.study_dir} ({answered_rounds(rep.study_dir)}/{rep.rounds_total} rounds answered)"
    )
    return 0


def _engine_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--engine",
        choices=("auto", "ray", "local"),
        default="auto",
        help="where participants run: Ray (local, or --address), this machine's process pool, or auto "
        "(Ray when installed; default)",
    )
    p.add_argument("--address", help="a Ray cluster's address (ray://host:10001 or host:6379)")


def _port_or_off(text: str) -> str:
    """``--landmark-port``: a port number (0..65535) or ``off``."""
    if text == "off" or (text.isdigit() and 0 <= int(text) <= 65535):
        return text
    raise argparse.ArgumentTypeError(f"expected a port number (0..65535) or off, got {text!r}")


def _serve(args: argparse.Namespace) -> int:
    from app.session.simulate import round_config
    from app.web import serve
    from app.web._server import study_round_config
    from study.config import DEFAULT_STUDY, load_study
    from study.texts import StudyTexts

    study = load_study(Path(args.study)) if args.study else DEFAULT_STUDY
    texts = StudyTexts.load(Path(args.study).parent if args.study else None)  # every text checked now
    cfg = round_config(args.config) or study_round_config(study, args.study)
    serve(
        study,
        round_config=cfg,
        texts=texts,
        allowed_origins=tuple(args.allow_origin),
        leap_url=args.leap_url,
        webcam_url=args.webcam_url,
        browser_webcam=args.browser_webcam,
        landmark_port=None if args.landmark_port == "off" else int(args.landmark_port),
        track_dir=args.tracks,
        idle_end_s=args.idle_minutes * 60.0 if args.idle_minutes > 0 else None,
        host=args.host,
        port=args.port,
        experimenter_port=args.experimenter_port,
        data_root=args.data,
        practice_s=args.practice_s,
        max_sessions=args.max_sessions,
        exports_dir=args.exports,
    )
    return 0


def _review(args: argparse.Namespace) -> int:
    from app.sim.scene import SceneConfig
    from app.sim.visuals import SceneVisuals
    from app.web._review import review

    study_dir = Path(args.study_dir)
    if not study_dir.is_dir():
        raise CliError(f"{study_dir}: no such study folder")
    if not 0 <= args.port <= 65535:
        raise CliError(f"--port: expected a port from 0 to 65535 (0: a free one), got {args.port}")
    stills = Path(args.stills)
    if stills.resolve().is_relative_to(study_dir.resolve()):
        raise CliError(f"--stills: {stills} is inside the study folder; choose a folder outside it")
    review(
        study_dir,
        host=args.host,
        port=args.port,
        stills_dir=stills,
        visuals=SceneVisuals.of_scene(SceneConfig()),
    )
    return 0


def _analyze(args: argparse.Namespace) -> int:
    try:
        from study.analysis import AnalysisSettings, SettingError, analyze
    except ImportError as exc:
        raise CliError(f"the analysis (study.analysis) is not available here: {exc}") from None
    study = None
    if args.study:
        from study.config import load_study

        study = load_study(Path(args.study))  # its [analysis] table, when the study defines one
    if not Path(args.study_dir).is_dir():
        raise CliError(f"{args.study_dir}: no such study folder")
    settings = AnalysisSettings(chunk_limit=_chunk_limit(args))
    try:
        report = analyze(
            args.study_dir,
            args.out,
            settings,
            significance=args.significance,
            alpha=args.alpha,
            study=study,
        )
    except SettingError as exc:
        raise CliError(str(exc)) from None
    print(report.summary())
    return 0


def _demo(args: argparse.Namespace) -> int:
    """The main job on its embedded default: the built-in demo study in the browser (``serve``'s
    defaults, so every option ``serve`` reads is there)."""
    ns = build_parser().parse_args(["serve"])
    ns.practice_s = args.practice_s
    return _serve(ns)


def _chunk_limit_options(parser: argparse.ArgumentParser, refused: str) -> None:
    from study.mcapchunks import DEFAULT_LIMIT, MIB

    parser.add_argument(
        "--max-chunk-mb",
        type=float,
        metavar="MB",
        help=f"refuse an MCAP chunk that would inflate to more than MB MiB (default "
        f"{DEFAULT_LIMIT.max_bytes // MIB}; the recorder's chunks are under 1 MiB): {refused}",
    )
    parser.add_argument(
        "--max-chunk-ratio",
        type=float,
        metavar="R",
        help=f"refuse an MCAP chunk that would inflate to more than R times its compressed size "
        f"(default {DEFAULT_LIMIT.max_ratio:g}; the recorder's are 3-5x)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    p = argparse.ArgumentParser(prog="handover", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    commands: dict[str, Callable[[argparse.Namespace], int]] = {}

    v = sub.add_parser(
        "validate-impedance",
        help="the paper's impedance validation: wrenches on the gripper, simulated error vs the paper's "
        "equation and the force-only model",
    )
    v.add_argument("--behavior", default="both", choices=["rigid", "compliant", "both"])
    v.add_argument("--mode", default="paper", choices=["paper", "whole-body"])
    v.add_argument(
        "--actuation",
        default="paper",
        choices=["paper", "astrobee"],
        help="paper: ideal body wrench; astrobee: the real propulsion limits (adds the thruster figure)",
    )
    v.add_argument(
        "--cases",
        default="all",
        help="comma-separated: fx, fy, fz (force along x, y, z), tx, ty, tz (torque about x, y, z), "
        "oblique (all six at once); default all",
    )
    v.add_argument(
        "--rate",
        default="both",
        choices=["both", "study", "physics"],
        help="controller rate: the study's (HandoverConfig.control_dt_s, 100 Hz), the physics rate "
        "(1 kHz) or both (default)",
    )
    v.add_argument("--force", type=float, default=5.0, help="force of the force cases in N (default 5)")
    v.add_argument(
        "--torque", type=float, default=0.5, help="torque of the torque cases in N m (default 0.5)"
    )
    v.add_argument("--t-on", type=float, default=0.5, help="wrench starts (s)")
    v.add_argument("--t-off", type=float, default=3.5, help="wrench ends (s)")
    v.add_argument("--duration", type=float, default=10.0, help="simulated time per run (s)")
    v.add_argument("--out", default="out/validation", help="folder for the PNG, SVG and CSV files")
    commands["validate-impedance"] = _validate_impedance

    r = sub.add_parser("replay", help="run one round headless, as fast as possible, and print its outcome")
    r.add_argument("--task", required=True, choices=["r2h", "h2r", "collab"])
    r.add_argument("--behavior", required=True, choices=["rigid", "compliant"])
    r.add_argument(
        "--hand",
        required=True,
        help="a hand track or recording (path, or a name in data/tracks/), or virtual[:VARIANT]",
    )
    r.add_argument("--seed", type=int, default=0, help="seed of the virtual participant")
    r.add_argument("--log", help="write the round to this MCAP file")
    r.add_argument("--config", help="round configuration TOML (HandoverConfig; default: built-in)")
    r.add_argument("--check", action="store_true", help="exit 1 when the round fails")
    commands["replay"] = _replay

    sv = sub.add_parser("salvage", help="rebuild a valid, indexed MCAP file from one whose writer died")
    sv.add_argument("file")
    sv.add_argument("--out", help="output file (default FILE.salvaged.mcap)")
    _chunk_limit_options(sv, "skipped (exit status 1)")
    commands["salvage"] = _salvage

    rr = sub.add_parser(
        "repair",
        help="make a participant's folder open again after damage: backups first, every valid answer kept",
        description="Removes a half-made participant (an interrupted creation); restores a missing or "
        "unreadable session.json from session.json.tmp or a session.json.bak-*; keeps every valid line "
        "of answers.jsonl in order and drops the damaged ones (each reported by number); records the "
        "rounds left without an answer before an answered one as skipped (never run out of order); "
        "rebuilds the progress. Every file it changes is first copied to <name>.bak-<UTC time>.",
    )
    rr.add_argument("study_dir", help="the study folder (<root>/<study name>)")
    rr.add_argument("participant", help="participant id")
    commands["repair"] = _repair

    ex = sub.add_parser("export", help="long-format CSV of a study: one row per round per statement")
    ex.add_argument("study_dir")
    ex.add_argument("--csv", required=True)
    commands["export"] = _export

    tr = sub.add_parser("track", help="inspect or convert hand tracks and recordings")
    trs = tr.add_subparsers(dest="track_command", required=True)
    ti = trs.add_parser("info", help="frames, duration, rate, tracked fraction, hands")
    ti.add_argument("source")
    ti.add_argument("--json", action="store_true")
    ti.add_argument("--config", help="TOML file with a [hand] table (anchor, filter, retargeting)")
    tc = trs.add_parser("convert", help="write any hand source as a HandFrame track")
    tc.add_argument("source")
    tc.add_argument("out")
    tc.add_argument("--config", help="TOML file with a [hand] table")
    commands["track"] = _track

    wc = sub.add_parser(
        "webcam",
        help="webcam hand landmarks (MediaPipe, in its own .venv-webcam) streamed to the server",
        description="Arguments after 'webcam' go to tools/webcam/webcam_landmarks.py (--port, --show, ...).",
    )
    wc.add_argument("helper_args", nargs=argparse.REMAINDER)
    commands["webcam"] = _webcam

    rp = sub.add_parser(
        "run-participant",
        help="run a participant's remaining rounds headless with a virtual participant (created if new)",
    )
    rp.add_argument("study_dir", help="the study folder (<root>/<study name>)")
    rp.add_argument("participant", help="participant id ([A-Za-z0-9_-], e.g. P01)")
    rp.add_argument(
        "--study", help="study TOML (default: the folder's participants' study, else the paper's)"
    )
    rp.add_argument(
        "--pace",
        type=float,
        default=0.0,
        help="wall s per sim s: 0 = as fast as possible (default), 1 = real time",
    )
    rp.add_argument("--rounds", type=int, help="run at most N rounds now (default: all remaining)")
    rp.add_argument(
        "--effect", type=float, default=1.0, help="rigid minus compliant effect of the answers, scale points"
    )
    rp.add_argument("--config", help="round configuration TOML (HandoverConfig; default: built-in)")
    rp.add_argument(
        "--progress-every",
        type=float,
        default=1.0,
        help="print the sim time reached and flushed every S s of sim time (0 = never; default 1)",
    )
    commands["run-participant"] = _run_participant

    ss = sub.add_parser(
        "simulate-study", help="the whole protocol headless with virtual participants, in parallel processes"
    )
    ss.add_argument("--participants", type=int, required=True, help="number of virtual participants (P01..)")
    ss.add_argument("--out", required=True, help="the study folder to write (<root>/<study name>)")
    ss.add_argument("--jobs", type=int, default=1, help="worker processes (default 1: in this process)")
    ss.add_argument(
        "--study", help="study TOML (default: the folder's participants' study, else the paper's)"
    )
    ss.add_argument(
        "--effect", type=float, default=1.0, help="rigid minus compliant effect of the answers, scale points"
    )
    ss.add_argument("--seed", type=int, help="base seed of the study (replaces the study file's)")
    ss.add_argument(
        "--pace", type=float, default=0.0, help="wall s per sim s (default 0: as fast as possible)"
    )
    ss.add_argument("--config", help="round configuration TOML (HandoverConfig; default: built-in)")
    _engine_args(ss)
    commands["simulate-study"] = _simulate_study

    sw = sub.add_parser(
        "sweep", help="simulated studies over a grid of gains, thresholds, timing, participant variants"
    )
    sw.add_argument("sweep", help="the sweep file (TOML; see app/session/sweep.py)")
    sw.add_argument("--out", required=True, help="folder for the sweep's output (<out>/<sweep name>/)")
    sw.add_argument("--workers", type=int, default=2, help="Ray CPUs or pool processes (default 2)")
    _engine_args(sw)
    commands["sweep"] = _sweep

    se = sub.add_parser("serve", help="serve a study: participant and experimenter servers (127.0.0.1)")
    se.add_argument("--study", help="study definition (TOML); default: the built-in demo study")
    se.add_argument("--host", default="127.0.0.1")
    se.add_argument("--port", type=int, default=8080, help="participant port")
    se.add_argument("--experimenter-port", type=int, default=8081)
    se.add_argument("--data", default="data/studies", help="where participants' data go")
    se.add_argument("--practice-s", type=float, default=None, help="practice length (s); default the study's")
    se.add_argument("--max-sessions", type=int, default=4)
    se.add_argument(
        "--exports", default="out/exports", help="where the dashboard's study export writes (out/exports)"
    )
    se.add_argument("--config", help="round configuration TOML (HandoverConfig; default: built-in)")
    se.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="URL",
        help="a page origin besides the servers' own that may connect (a reverse proxy's public URL)",
    )
    se.add_argument("--leap-url", help="offer participants a live Leap Motion (its service's ws:// URL)")
    se.add_argument(
        "--webcam-url", help="offer the webcam helper's landmarks (tcp://host:port, see `webcam`)"
    )
    se.add_argument(
        "--browser-webcam",
        action="store_true",
        help="offer participants their own webcam, hand-tracked in their browser (MediaPipe; the video "
        "stays there)",
    )
    se.add_argument(
        "--landmark-port",
        type=_port_or_off,
        default="0",
        help="with --browser-webcam: the port where participants' browsers send their hand landmarks "
        "(default 0: a free one, printed at start; open it too where a firewall stands between; off: "
        "they go over the page's own connection, ~70 ms later under software WebGL)",
    )
    se.add_argument(
        "--tracks", default="data/tracks", help="the folder of recorded hands participants may pick"
    )
    se.add_argument(
        "--idle-minutes",
        type=float,
        default=10.0,
        help="end a session no page has shown this long (the participant resumes by code; 0 = never)",
    )
    commands["serve"] = _serve

    an = sub.add_parser("analyze", help="the study's analysis: figures, tests and tables from a study folder")
    an.add_argument("study_dir", help="the study folder (<root>/<study name>)")
    an.add_argument("--out", required=True, help="folder for the report (outside the study folder)")
    an.add_argument(
        "--significance",
        metavar="METHOD",
        help="p-values of the 'significant' marks: exact, normal, normal-cc or t, raw; add -holm for the "
        "Holm-adjusted ones (e.g. exact-holm). Default: the study's [analysis] significance, else t "
        "(raw p of the paired t-test, as the paper reports raw p)",
    )
    an.add_argument(
        "--alpha", type=float, help="significance level (default: the study's [analysis] alpha, else 0.05)"
    )
    an.add_argument("--study", help="study TOML whose [analysis] table sets significance and alpha")
    _chunk_limit_options(an, "where the reading of that file stops (the report says so)")
    commands["analyze"] = _analyze

    rv = sub.add_parser(
        "review", help="play recorded rounds back in the browser: any round of any participant (127.0.0.1)"
    )
    rv.add_argument("study_dir", help="the study folder (<root>/<study name>)")
    rv.add_argument("--host", default="127.0.0.1")
    rv.add_argument("--port", type=int, default=8082)
    rv.add_argument(
        "--stills", default="out/review-stills", help="folder for the PNG stills (default out/review-stills)"
    )
    commands["review"] = _review

    d = sub.add_parser("demo", help="the main job on its built-in defaults: the demo study in the browser")
    d.add_argument("--practice-s", type=float, default=None)
    commands["demo"] = _demo

    p.set_defaults(_commands=commands)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``handover`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args._commands[args.command](args)
    except CliError as exc:
        print(f"handover {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"handover {args.command}: error: {_os_error(exc)}", file=sys.stderr)
        return 2
    except (ValueError, RuntimeError) as exc:
        print(f"handover {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        again = " (what finished is kept: run the same command again to resume)"
        resumable = args.command in ("sweep", "simulate-study", "run-participant")
        bar = "\n" if args.command in ("sweep", "simulate-study") else ""  # end the progress bar's line
        print(f"{bar}handover {args.command}: interrupted{again if resumable else ''}", file=sys.stderr)
        return 130


def _one_line(message: str, limit: int = 1000) -> str:
    """``message`` on one line, its middle cut when it is longer than ``limit`` (a 10 kB name in it)."""
    message = " ".join(message.splitlines())
    if len(message) <= limit:
        return message
    half = limit // 2 - 20
    return f"{message[:half]} ... ({len(message)} characters) ... {message[-half:]}"


def _os_error(exc: OSError) -> str:
    """``<file>: <what>`` without ``[Errno N]``, a long file name cut short."""
    name = str(exc.filename) if exc.filename is not None else ""
    if len(name) > 160:
        name = f"{name[:140]}... ({len(name)} characters)"
    what = exc.strerror or str(exc)
    return f"{name}: {what}" if name else what


if __name__ == "__main__":
    raise SystemExit(main())
