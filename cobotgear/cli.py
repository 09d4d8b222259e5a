"""`cobotgear` command line: argument parsing only; each subcommand calls a `main`-style function."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path

from common.config import METHODS, ControlConfig


def _experiment(args: argparse.Namespace) -> int:
    from cobotgear.experiments import NAMES, run_experiments

    names = list(NAMES) if args.name == "all" else [args.name]
    overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"cobotgear experiment: --set {item!r}: expected FIELD=VALUE")
        overrides[key] = _toml_value(value)
    try:
        report = run_experiments(
            names, Path(args.out), not args.no_progress, args.method, overrides, args.command_line
        )
    except (ValueError, TypeError) as exc:
        raise SystemExit(f"cobotgear experiment: {exc}") from exc
    for name, runs in report["experiments"].items():
        print(f"\n{name}:")
        for m in runs:
            md = m["min_hand_robot_distance_m"]
            print(
                f"  {m['name']:<22} {m['method']:<9} collisions {m['collisions']}  "
                f"min distance {'-' if md is None else f'{md:.3f} m':>8}  "
                f"path {m['path_length_m']:.3f} m  duration {m['task_duration_s']:.2f} s  "
                f"goals {m['goals_reached']}/{m['goals_total']}  "
                f"mode switches {m['mode_switches']}"
            )
    print(f"\nfigures: {', '.join(report['figures'].values())}")
    print(f"metrics: {Path(args.out) / 'metrics.json'}")
    from cobotgear.experiments import markdown_table

    print(f"\nthe README's table:\n{markdown_table(report)}")
    return 0


def _toml_value(text: str) -> object:
    """A --set value as TOML reads it (0.05, "paper", [1.0, 2.0]); a bare word as a string."""
    import tomllib

    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    return tuple(value) if isinstance(value, list) else value


def _bench(args: argparse.Namespace) -> int:
    from cobotgear import bench
    from common.config import REALTIME_MAX_PRIORITY
    from services.runtime.scheduling import restart_single_threaded

    if args.plot is not None and args.what != "pipeline":
        print("cobotgear bench: error: --plot is for the pipeline benchmark", file=sys.stderr)
        return 2
    cases = None
    if args.case:
        if args.what != "pipeline":
            print("cobotgear bench: error: --case is for the pipeline benchmark", file=sys.stderr)
            return 2
        try:
            cases = tuple(tuple(int(n) for n in c.lower().split("x", 1)) for c in args.case)
            if any(len(c) != 2 or min(c) < 1 or max(c) > 16 for c in cases):
                raise ValueError
        except ValueError:
            print(
                f"cobotgear bench: error: --case {' '.join(args.case)}: each must be "
                "HANDSxROBOTS, 1 to 16 each (e.g. 8x4)",
                file=sys.stderr,
            )
            return 2
    if (
        args.runs is not None or args.load is not None or args.realtime is not None
    ) and args.what != "availability":
        print(
            "cobotgear bench: error: --runs, --load and --realtime are for the availability "
            "benchmark",
            file=sys.stderr,
        )
        return 2
    if args.runs is not None and not 1 <= args.runs <= 1000:
        print(f"cobotgear bench: error: --runs {args.runs}: must be 1 to 1000", file=sys.stderr)
        return 2
    if args.load is not None and not 0 <= args.load <= 64:
        print(f"cobotgear bench: error: --load {args.load}: must be 0 to 64", file=sys.stderr)
        return 2
    if args.realtime is not None and not 0 <= args.realtime <= REALTIME_MAX_PRIORITY:
        print(
            f"cobotgear bench: error: --realtime {args.realtime}: must be 0 (ordinary) to "
            f"{REALTIME_MAX_PRIORITY}",
            file=sys.stderr,
        )
        return 2
    if args.realtime and args.own_process:
        restart_single_threaded()  # its launcher runs real-time too (launcher.main)
    figures = bench.run(
        args.what, args.plot, cases, args.command_line, args.runs, args.load, args.realtime or 0
    )
    print(json.dumps(figures, indent=2) if args.json else bench.format_table(figures))
    return 0


def _up(args: argparse.Namespace) -> int:
    from cobotgear.launcher import UpConfig, check_plan
    from cobotgear.launcher import main as up
    from common.cell import DEFAULT_CELL_FILE, check_endpoint, load_cell
    from services.runtime.scheduling import restart_single_threaded

    try:
        tracker, *replay = args.tracker
        if tracker == "replay" and len(replay) != 1:
            raise ValueError("--tracker replay needs the recording: --tracker replay FILE")
        if tracker != "replay" and replay:
            raise ValueError(f"--tracker {tracker}: takes no file ({' '.join(replay)!r})")
        cell = load_cell(args.cell or DEFAULT_CELL_FILE)
        if args.robots is not None or args.hands is not None:
            cell = cell.with_counts(args.robots, args.hands)
        if args.listen is not None:
            cell = dataclasses.replace(cell, endpoint=check_endpoint("--listen", args.listen))
        cfg = UpConfig(
            cell,
            tracker,
            replay[0] if replay else None,
            args.task,
            args.duration,
            tuple(args.rerun),
            args.seed,
            Path(args.out),
            hand_stale_s=args.hand_stale,
            state_stale_s=args.state_stale,
            hung_fail_s=args.hung_fail,
            grpc_port=args.grpc_port,
            web_port=args.web_port,
        )
        check_plan(cfg)  # every service's config, from the cell, before anything starts
        if cfg.cell.scheduling.realtime_priority and args.own_process:
            restart_single_threaded()  # the launcher runs real-time too (launcher.main)
    except ValueError as exc:
        print(f"cobotgear up: error: {exc}", file=sys.stderr)
        return 2
    import zenoh

    try:
        return up(cfg)
    except zenoh.ZError as exc:  # the endpoint cannot be listened on (in use, no such address)
        message = str(exc).split(" at /")[0]
        print(
            f"cobotgear up: error: cannot listen on {cfg.cell.endpoint}: {message}", file=sys.stderr
        )
        return 2


def _faults(args: argparse.Namespace) -> int:
    from cobotgear.faults import FaultsConfig, cases_table, format_table, run_faults

    if args.list:
        print(cases_table())
        return 0
    try:
        only = tuple(n for n in (args.only or "").split(",") if n)
        cfg = FaultsConfig(Path(args.out), only)
    except ValueError as exc:
        print(f"cobotgear faults: error: {exc}", file=sys.stderr)
        return 2
    report = run_faults(
        cfg, None if args.json else lambda n: print(n, flush=True), args.command_line
    )
    print(json.dumps(report, indent=2) if args.json else format_table(report))
    return 0 if report["passed"] == report["total"] else 1


def _tree(args: argparse.Namespace) -> int:
    from common.control.tree import build_tree

    print(build_tree(ControlConfig()).render())
    return 0


def _urcontroller(args: argparse.Namespace) -> int:
    from cobotgear.urcontroller.service import run

    return run(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cobotgear", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("experiment", help="reproduce the paper's experiments lock-step in MuJoCo")
    e.add_argument(
        "name",
        choices=["theta", "dat", "triangle", "pickplace", "forearm", "approach", "grip", "all"],
    )
    e.add_argument("--out", default="out/experiments", help="directory for PNGs and metrics.json")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.add_argument(
        "--method",
        choices=METHODS,
        default=None,
        help=f"control law for every run (default: ControlConfig's, {ControlConfig().method}); "
        "forearm always runs both",
    )
    e.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a ControlConfig field in every run, e.g. --set theta_band_deg=0",
    )
    e.set_defaults(func=_experiment)

    b = sub.add_parser("bench", help="print performance figures")
    b.add_argument(
        "what",
        choices=[
            "core",
            "pipeline",
            "geometry",
            "telemetry",
            "stopping",
            "reach",
            "levers",
            "availability",
        ],
    )
    b.add_argument("--json", action="store_true", help="the same figures as JSON")
    b.add_argument(
        "--plot",
        metavar="PNG",
        default=None,
        help="pipeline: the latency distribution of each case against its floor, as a PNG",
    )
    b.add_argument(
        "--case",
        nargs="+",
        metavar="HxR",
        default=None,
        help="pipeline: only these cases, hands x robots (default: 1x1 4x2 8x4)",
    )
    b.add_argument("--runs", type=int, default=None, help="availability: demo runs (default 20)")
    b.add_argument(
        "--load", type=int, default=None, help="availability: busy processes beside (default 1)"
    )
    b.add_argument(
        "--realtime",
        type=int,
        default=None,
        metavar="PRIO",
        help="availability: run the cell's services under SCHED_FIFO at PRIO (default 0: no)",
    )
    b.set_defaults(func=_bench)

    f = sub.add_parser("faults", help="run every fault and attack against a live cell, measured")
    f.add_argument("--out", default="out/faults", help="directory for faults.json and faults.md")
    f.add_argument("--only", metavar="NAME,...", default=None, help="run only these cases")
    f.add_argument("--json", action="store_true", help="print the report as JSON")
    f.add_argument(
        "--list", action="store_true", help="print every case and what it expects, run nothing"
    )
    f.set_defaults(func=_faults)

    t = sub.add_parser("tree", help="print the behaviour tree with the default thresholds")
    t.set_defaults(func=_tree)

    u = sub.add_parser("up", help="start a whole cell as local processes on loopback")
    u.add_argument(
        "--cell", metavar="FILE", default=None, help="the cell file (default deploy/cell.toml)"
    )
    u.add_argument(
        "--robots",
        type=int,
        default=None,
        metavar="N",
        help="N robots: the file's first ones, then more at default bases",
    )
    u.add_argument(
        "--hands",
        type=int,
        default=None,
        metavar="N",
        help="N hands: the file's first ones, then hand{i}",
    )
    u.add_argument(
        "--tracker",
        nargs="+",
        default=["synthetic"],
        metavar="SOURCE",
        help="synthetic | replay FILE | none (external clients publish the hands)",
    )
    u.add_argument(
        "--task",
        default=None,
        help="triangle | pickplace | idle | FILE (default: the file's, else triangle)",
    )
    u.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: run until Ctrl-C)",
    )
    u.add_argument(
        "--rerun",
        nargs="+",
        default=["none"],
        metavar="MODE",
        help="save PATH | serve | web | none",
    )
    u.add_argument(
        "--listen",
        default=None,
        metavar="ENDPOINT",
        help="the endpoint every process and external client connects to (default: the "
        "cell file's [cell] endpoint)",
    )
    u.add_argument(
        "--grpc-port",
        type=int,
        default=None,
        metavar="PORT",
        help="with --rerun serve|web: the port remote viewers connect to (default 9876)",
    )
    u.add_argument(
        "--web-port",
        type=int,
        default=None,
        metavar="PORT",
        help="with --rerun web: the web viewer's port (default 9090)",
    )
    u.add_argument("--seed", type=int, default=None, help="seed of the synthetic humans")
    u.add_argument("--out", default="out", help="directory for logs, statistics and the summary")
    u.add_argument(
        "--hand-stale",
        type=float,
        default=None,
        metavar="S",
        help="a seen hand silent this long stops the robots (default 0.05 s)",
    )
    u.add_argument(
        "--state-stale",
        type=float,
        default=None,
        metavar="S",
        help="a robot state this old stops the robot (default 0.05 s)",
    )
    u.add_argument(
        "--hung-fail",
        type=float,
        default=1.0,
        metavar="S",
        help="a control-path service silent this long makes the run exit 1 (default 1 s)",
    )
    u.set_defaults(func=_up)

    from cobotgear.urcontroller.service import add_arguments
    from services import clis

    r = sub.add_parser(
        "urcontroller", help="an emulated UR controller (RTDE, dashboard, script ports) on ADDR"
    )
    add_arguments(r)
    r.set_defaults(func=_urcontroller)

    clis.register(sub)
    from cobotgear import calibrate, compose, health, robot
    from cobotgear.campaign import cli as campaign

    campaign.register(sub)
    calibrate.register(sub)
    compose.register(sub)
    health.register(sub)
    robot.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    given = argv
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    args.command_line = shlex.join(["cobotgear", *argv])  # for the results' provenance
    args.own_process = given is None  # not a call from a test: the command may restart itself
    return int(args.func(args) or 0)


def run() -> None:
    """The `cobotgear` command: `main`, then exit at once (services.runtime.exit_now).

    Interpreter teardown of the native runtimes took ~2 s after a service's loop had stopped
    (a container of the cell: SIGTERM at 0.26 s, the service's last line at 0.32 s, the
    process gone at 2.4 s), so `docker compose down` waited on teardown that does nothing.
    """
    from services.runtime.lifecycle import exit_now

    exit_now(main())


if __name__ == "__main__":
    run()
