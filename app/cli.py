"""The ``handover`` command. Subcommands import their modules lazily so ``--help`` stays fast."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path


class CliError(Exception):
    """An error to report to the user in one line, with exit status 2."""


def _validate_impedance(args: argparse.Namespace) -> int:
    from app.control.validation import ValidationConfig, plot, run_validation, summary_lines, write_csv

    behaviors = ["rigid", "compliant"] if args.behavior == "both" else [args.behavior]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for b in behaviors:
        try:
            cfg = ValidationConfig(
                behavior=b,
                mode=args.mode,
                actuation=args.actuation,
                force_n=args.force,
                axis=args.axis,
                t_on_s=args.t_on,
                t_off_s=args.t_off,
                duration_s=args.duration,
            )
        except ValueError as exc:
            raise CliError(str(exc)) from None
        r = run_validation(cfg)
        results.append(r)
        csv_path = out / f"validate-{b}-{args.mode}.csv"
        write_csv(r, csv_path)
        print("\n".join(summary_lines(r)))
        print(f"  time series: {csv_path}")
    png = out / f"validate-{'-'.join(behaviors)}-{args.mode}.png"
    plot(results, png)
    print(f"figure: {png}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    ns = argparse.Namespace(
        behavior="both",
        mode="paper",
        actuation="paper",
        force=5.0,
        axis="x",
        t_on=0.5,
        t_off=3.5,
        duration=10.0,
        out=args.out,
    )
    return _validate_impedance(ns)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    p = argparse.ArgumentParser(prog="handover", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    commands: dict[str, Callable[[argparse.Namespace], int]] = {}

    v = sub.add_parser(
        "validate-impedance",
        help="the paper's impedance validation: a force on the gripper, actual vs model-predicted error",
    )
    v.add_argument("--behavior", default="both", choices=["rigid", "compliant", "both"])
    v.add_argument("--mode", default="paper", choices=["paper", "whole-body"])
    v.add_argument(
        "--actuation",
        default="paper",
        choices=["paper", "astrobee"],
        help="paper: ideal body wrench; astrobee: the real propulsion limits",
    )
    v.add_argument("--force", type=float, default=5.0, help="force in N (default 5)")
    v.add_argument("--axis", default="x", choices=["x", "y", "z"])
    v.add_argument("--t-on", type=float, default=0.5, help="force starts (s)")
    v.add_argument("--t-off", type=float, default=3.5, help="force ends (s)")
    v.add_argument("--duration", type=float, default=10.0, help="simulated time (s)")
    v.add_argument("--out", default="out/validation", help="folder for the PNG and CSV files")
    commands["validate-impedance"] = _validate_impedance

    d = sub.add_parser("demo", help="run the main job on its built-in defaults")
    d.add_argument("--out", default="out/demo")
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
        print(f"handover {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"handover {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
