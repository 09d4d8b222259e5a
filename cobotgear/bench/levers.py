"""`cobotgear bench levers`: each performance lever, the pipeline's 1×1 case with it and without.

A lever is a setting the services read at start-up; each run of `pipeline.case` (the cell, then
its floor) is made with one value of it, the values alternating in pairs whose order flips
(A B, B A, A B …), so that a machine whose speed drifts over the minutes weighs on both alike,
and run i of one value is paired with run i of the other. Per value, the median over its runs
of: the hand-to-command latency (p50, p99) and its ratio to the floor's, the slowest robot's
state and command rates, the CPU of the control path (supervisor + controller + robot_io: % of
one core, per message), the longest garbage-collector pass in a control-path service.

Each lever names the figure it is meant to move (its `target`). A value is kept only if it wins:
a lower target than the baseline (the first value) in every pair of runs, at a median
control-path CPU per message (a cell that moves more messages spends more CPU) no higher than the
highest of the baseline's own runs. One run's e2e p99 on two shared cores moves by 2× from run to
run, so a lever that is not measured to win in every pair is not kept. Today's levers:

* `gc` (target: the longest collector pass on the control path): the collector's policy once a
  service is up (`services.runtime.lifecycle.settle_memory`, the `COBOTGEAR_GC` environment
  variable), Python's own against `freeze`;
* `transport` (target: the e2e p99): the cell's Zenoh endpoint on this host, TCP on loopback
  against a Unix socket (`unixsock-stream/PATH`, which the cell file's `endpoint` takes); the
  floor runs on the same transport, so each has its own floor;
* `steps` (target: the control path's share of a core): what the controller steps on, every
  input (each robot state, and each sample of a hand within `react_radius_m` of the arm)
  against the robot's states alone (`[controller] step_on_hands = false`: a hand's sample waits
  for the next state, at most one arm period, 2 ms). The arm takes one command per period, so a step on a
  hand's sample is followed within that period by the step on the next state, and the robot
  acts on the later one.
"""

from __future__ import annotations

import os
import statistics
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

CONTROL_PATH = ("supervisor", "controller", "robot_io")


def _with_env(name: str, value: str, run: Callable[..., dict]) -> dict:
    before = os.environ.get(name)
    os.environ[name] = value
    try:
        return run()
    finally:
        if before is None:
            del os.environ[name]
        else:
            os.environ[name] = before


def _unix_socket(directory: Path) -> str:
    directory.mkdir(parents=True, exist_ok=True)
    return f"unixsock-stream/{directory / 'zenoh.sock'}"


def _gc(value: str, duration_s: float) -> dict:
    from cobotgear.bench.pipeline import case

    return _with_env("COBOTGEAR_GC", value, lambda: case(1, 1, duration_s))


def _transport(value: str, duration_s: float) -> dict:
    from cobotgear.bench.pipeline import case

    return case(1, 1, duration_s, endpoint=_unix_socket if value == "unixsock" else None)


def _steps(value: str, duration_s: float) -> dict:
    from cobotgear.bench.pipeline import case

    return case(1, 1, duration_s, tables={"controller": {"step_on_hands": value == "inputs"}})


@dataclass(frozen=True)
class Lever:
    values: tuple[str, ...]  # the baseline first
    target: str  # the figure of `_figures` the lever is meant to lower
    run: Callable[[str, float], dict]  # one run of the 1×1 case with a value


LEVERS: dict[str, Lever] = {
    "gc": Lever(("python", "freeze"), "control_path_gc_max_ms", _gc),
    "transport": Lever(("tcp", "unixsock"), "e2e_p99_ms", _transport),
    "steps": Lever(("inputs", "states"), "control_path_pct", _steps),
}


def _figures(case: dict) -> dict:
    """What one run says about a lever."""
    services = case["services"]
    lat = case["latency_ms"] or {}
    return {
        "e2e_p50_ms": lat.get("p50"),
        "e2e_p99_ms": lat.get("p99"),
        "p99_ratio": (case["latency_ratio"] or {}).get("p99"),
        "state_hz": case["slowest_robot"]["state_hz"],
        "command_hz": case["slowest_robot"]["command_hz"],
        "control_path_pct": round(
            sum(services[k]["cpu_pct_of_core"] or 0.0 for k in CONTROL_PATH if k in services), 1
        ),
        "control_path_us_per_msg": _us_per_msg(services),
        "gc_ms_per_s": {k: v.get("gc_ms_per_s") for k, v in services.items()},
        "gc_max_ms": {k: v.get("gc_max_ms") for k, v in services.items()},
        "control_path_gc_max_ms": max(
            (services[k].get("gc_max_ms") or 0.0 for k in CONTROL_PATH if k in services),
            default=None,
        ),
        "protective_stops": case.get("protective_stops", {}),
        "load_average": case["load_average"],
    }


def _us_per_msg(services: dict) -> float | None:
    """The control path's CPU per message: a cell that moves more messages spends more CPU, so
    the share of a core alone would charge a lever for the rate it wins."""
    path = [services[k] for k in CONTROL_PATH if k in services]
    rates = [(s["cpu_us_per_msg"], s["msgs_per_s"]) for s in path]
    if not rates or any(u is None or r is None for u, r in rates):
        return None
    total = sum(r for _, r in rates)
    return round(sum(u * r for u, r in rates) / total, 1) if total else None


def _median(runs: list[dict], key: str) -> float | None:
    xs = [r[key] for r in runs if r[key] is not None]
    return round(statistics.median(xs), 2) if xs else None


FIGURES = (
    "e2e_p50_ms",
    "e2e_p99_ms",
    "p99_ratio",
    "state_hz",
    "command_hz",
    "control_path_pct",
    "control_path_us_per_msg",
    "control_path_gc_max_ms",
)


def measure(lever: str, runs: int = 3, duration_s: float = 12.0) -> dict:
    """`runs` runs of the 1×1 case per value of `lever`, alternating: each run's figures, their
    medians per value, and the value `kept` (see `winner`)."""
    lv = LEVERS[lever]
    per_value: dict[str, list[dict]] = {v: [] for v in lv.values}
    for i in range(runs):
        # A B, then B A: a machine that slows over the minutes would otherwise always charge
        # the value run second
        for v in lv.values if i % 2 == 0 else reversed(lv.values):
            per_value[v].append(_figures(lv.run(v, duration_s)))
    medians = {v: {k: _median(rs, k) for k in FIGURES} for v, rs in per_value.items()}
    return {
        "values": list(lv.values),
        "target": lv.target,
        "runs": per_value,
        "median": medians,
        "kept": winner(per_value, medians, lv.values, lv.target),
    }


def winner(
    runs: dict[str, list[dict]], medians: dict[str, dict], values: tuple[str, ...], target: str
) -> str:
    """The value kept: one whose `target` is below the baseline's (`values[0]`) in every pair of
    runs, and whose median control-path CPU per message is within the baseline's own runs (no
    more than the highest of them: a difference inside the baseline's own run-to-run spread is
    not a measured cost); of several, the lowest median target; else the baseline."""
    base = values[0]
    kept, best = base, medians[base][target]
    for v in values[1:]:
        pairs = list(zip(runs[base], runs[v]))
        if not pairs or any(a[target] is None or b[target] is None for a, b in pairs):
            continue
        if not all(b[target] < a[target] for a, b in pairs):
            continue
        cpu = medians[v]["control_path_us_per_msg"]
        spread = [r["control_path_us_per_msg"] for r in runs[base]]
        if cpu is None or None in spread or cpu > max(spread):
            continue
        if best is None or medians[v][target] < best or kept == base:
            kept, best = v, medians[v][target]
    return kept


def run(levers: tuple[str, ...] = tuple(LEVERS), runs: int = 3) -> dict:
    return {"levers": {name: measure(name, runs) for name in levers}}


def format_table(fig: dict) -> str:
    from cobotgear.provenance import describe

    lines = [
        describe(fig["provenance"]),
        "",
        "each lever in the pipeline's 1x1 case, medians over its alternating runs",
        f"  {'lever':>12}  {'runs':>4}  {'e2e p50':>7}  {'p99':>6}  {'/floor':>6}  "
        f"{'states':>6}  {'cmds':>5}  {'control path':>12}  {'µs/msg':>6}  {'gc max':>6}  kept",
    ]
    for name, lv in fig["levers"].items():
        for v in lv["values"]:
            m = lv["median"][v]
            lines.append(
                f"  {name + '=' + v:>12}  {len(lv['runs'][v]):>4}  {m['e2e_p50_ms']!s:>7}  "
                f"{m['e2e_p99_ms']!s:>6}  {m['p99_ratio']!s:>6}  {m['state_hz']!s:>6}  "
                f"{m['command_hz']!s:>5}  {str(m['control_path_pct']) + ' %':>12}  "
                f"{m['control_path_us_per_msg']!s:>6}  {m['control_path_gc_max_ms']!s:>6}  "
                f"{'yes' if lv['kept'] == v else ''}"
            )
    lines.append("  (latency ms, hand sample to the command that acted on it; rates Hz; CPU")
    lines.append("   of supervisor + controller + robot_io, % of one core and per message; the")
    lines.append("   longest collector pass among them, ms)")
    return "\n".join(lines)
