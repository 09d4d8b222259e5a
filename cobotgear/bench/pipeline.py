"""`cobotgear bench pipeline`: the cell over Zenoh against its floor, in one run.

For each case (hands × robots) the whole cell runs (`cobotgear up`: synthetic hands, triangle
task, every process on this machine), then its floor (`cobotgear/bench/floor.py`: the same
processes, keys, payload sizes and rates, nothing but msgpack in them), each for `duration_s`
once every process is ready. Figures:

* per robot, the rate of its states (published by robot_io) and of its commands (arriving at
  robot_io), after `warmup_s`;
* the latency from a hand sample leaving its tracker to the first command that acted on it
  reaching robot_io (two hops: tracker → controller → robot_io), and the floor's over the
  same hops: quantiles, and the distribution (`survival`) that `--plot` draws;
* per service, its CPU per message: the process's CPU time from ready to stop (all its
  threads, as /proc/<pid>/stat counts them) over the samples it took in and put out in that
  window (`services.runtime.Traffic`), and the floor's;
* the ratio of each to the floor's.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

SERVICE_KINDS = ("tracker", "sim", "robot_io", "supervisor", "controller")
CASES = ((1, 1), (4, 2), (8, 4))


def _quantiles(lat_ms: np.ndarray) -> dict:
    if not len(lat_ms):
        return {}
    return {
        "p50": round(float(np.percentile(lat_ms, 50)), 3),
        "p99": round(float(np.percentile(lat_ms, 99)), 3),
        "p99.9": round(float(np.percentile(lat_ms, 99.9)), 3),
        "n": len(lat_ms),
    }


def survival(lat_ms: np.ndarray, points: int = 200) -> list[list[float]]:
    """The share of samples above each latency, as the steps of its curve: `[latency ms, share
    of samples at or above it]`, ascending, at up to `points` ranks spaced evenly on a log scale
    of the share (from every sample down to the slowest one), so the tail keeps its detail."""
    x = np.sort(np.asarray(lat_ms, dtype=float))
    n = len(x)
    if not n:
        return []
    at_or_above = np.unique(np.round(np.geomspace(n, 1, min(points, n))).astype(int))
    return [[round(float(x[n - k]), 4), round(k / n, 7)] for k in sorted(at_or_above, reverse=True)]


def _rate_hz(periods_ns: list[int], warmup_s: float) -> float:
    periods = np.array(periods_ns, dtype=float)
    periods = periods[np.cumsum(periods) > warmup_s * 1e9]
    return round(float(1e9 / periods.mean()), 1) if len(periods) else 0.0


def _services(traffic_dir: Path) -> dict:
    """Per service kind (every instance summed) and per process: CPU and messages."""
    procs: dict[str, dict] = {}
    for path in sorted(traffic_dir.glob("*.json")):
        fig = json.loads(path.read_text())
        procs[fig["name"]] = fig
    kinds: dict[str, dict] = {}
    for kind in SERVICE_KINDS:
        mine = [f for name, f in procs.items() if name.split("/")[0] == kind]
        if not mine:
            continue
        cpu = sum(f["cpu_s"] for f in mine)
        msgs = sum(f["received"] + f["sent"] for f in mine)
        wall = max(f["wall_s"] for f in mine)
        kinds[kind] = {
            "processes": len(mine),
            "cpu_us_per_msg": round(1e6 * cpu / msgs, 1) if msgs else None,
            "cpu_pct_of_core": round(100 * cpu / wall, 1) if wall else None,
            "msgs_per_s": round(msgs / wall) if wall else None,
            # the garbage collector's share (see services.runtime.lifecycle.settle_memory)
            "gc_ms_per_s": round(1e3 * sum(f.get("gc_s", 0.0) for f in mine) / wall, 2)
            if wall
            else None,
            "gc_max_ms": round(max(f.get("gc_max_ms", 0.0) for f in mine), 2),
            "gc_full_passes": sum(f.get("gc_passes", [0, 0, 0])[2] for f in mine),
        }
    return kinds


def _latencies(stats_dir: Path, robots: tuple[str, ...]) -> np.ndarray:
    lat: list[int] = []
    for r in robots:
        path = stats_dir / f"{r}.json"
        if path.is_file():
            x = json.loads(path.read_text())["latency_ns"]
            lat += x[len(x) // 6 :]  # the first sixth: the cell settling
    return np.array(lat, dtype=float) / 1e6


def _with_traffic_dir(directory: Path, run):
    from services.runtime.traffic import TRAFFIC_DIR_ENV

    directory.mkdir(parents=True, exist_ok=True)
    before = os.environ.get(TRAFFIC_DIR_ENV)
    os.environ[TRAFFIC_DIR_ENV] = str(directory)
    try:
        return run()
    finally:
        if before is None:
            del os.environ[TRAFFIC_DIR_ENV]
        else:
            os.environ[TRAFFIC_DIR_ENV] = before


def case(
    n_hands: int,
    n_robots: int,
    duration_s: float = 12.0,
    warmup_s: float = 2.0,
    endpoint: Callable[[Path], str] | None = None,
    tables: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict:
    """One case, cell then floor: its figures, the latency distributions among them.
    `endpoint(directory)`: the Zenoh endpoint each of the two runs listens on, given a scratch
    directory of its own (default: a free TCP port on loopback). `tables`: cell-file values
    the cell runs with (`{"controller": {"step_on_hands": False}}`); the floor has no use for
    them."""
    from cobotgear.bench.floor import run_floor
    from cobotgear.bench.host import free_endpoint
    from cobotgear.launcher import UpConfig, plan
    from cobotgear.launcher import main as up
    from common.cell import CellConfig, with_table_values

    def where(directory: Path) -> str:
        return free_endpoint() if endpoint is None else endpoint(directory)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cell = dataclasses.replace(
            CellConfig.local(n_robots, n_hands), endpoint=where(root / "cell-endpoint")
        )
        for table, values in (tables or {}).items():
            cell = with_table_values(cell, table, **values)
        cfg = UpConfig(cell, "synthetic", None, "triangle", duration_s, out_dir=root / "cell")
        load_before = os.getloadavg()[0]
        code = _with_traffic_dir(root / "cell" / "traffic", lambda: up(cfg, quiet=True))
        per_robot = {}
        for r in cell.robot_names:
            stats = json.loads((root / "cell" / "stats" / f"{r}.json").read_text())
            per_robot[r] = {
                "state_hz": _rate_hz(stats.get("state_period_ns", []), warmup_s),
                "command_hz": _rate_hz(stats["command_period_ns"], warmup_s),
            }
        lat = _latencies(root / "cell" / "stats", cell.robot_names)
        services = _services(root / "cell" / "traffic")
        summary = json.loads((root / "cell" / "summary.json").read_text())

        floor_cell = dataclasses.replace(cell, endpoint=where(root / "floor-endpoint"))
        floor_dir = root / "floor"
        (floor_dir / "stats").mkdir(parents=True, exist_ok=True)
        floor_ok = _with_traffic_dir(
            floor_dir / "traffic", lambda: run_floor(floor_cell, duration_s, floor_dir)
        )
        floor_lat = _latencies(floor_dir / "stats", cell.robot_names)
        floor_services = _services(floor_dir / "traffic")
        load_after = os.getloadavg()[0]

    lat_q, floor_q = _quantiles(lat), _quantiles(floor_lat)
    fig = {
        "hands": n_hands,
        "robots": n_robots,
        "processes": len(plan(cfg)),  # what the launcher started, not what reported back
        "exit_ok": code == 0,
        "floor_ok": floor_ok,
        "load_average": [round(load_before, 1), round(load_after, 1)],
        "per_robot": per_robot,
        "slowest_robot": {
            "state_hz": min(r["state_hz"] for r in per_robot.values()),
            "command_hz": min(r["command_hz"] for r in per_robot.values()),
        },
        "latency_ms": lat_q,
        "floor_latency_ms": floor_q,
        "latency_ratio": {
            k: round(lat_q[k] / floor_q[k], 2) for k in ("p50", "p99", "p99.9") if lat_q and floor_q
        },
        "services": services,
        "floor_services": floor_services,
        "cpu_per_msg_ratio": {
            k: round(v["cpu_us_per_msg"] / floor_services[k]["cpu_us_per_msg"], 2)
            for k, v in services.items()
            if k in floor_services and v["cpu_us_per_msg"] and floor_services[k]["cpu_us_per_msg"]
        },
        "protective_stops": summary.get("protective_stops", {}),
        "latency_distribution": {"cell": survival(lat), "floor": survival(floor_lat)},
    }
    return fig


def run(plot: str | None = None, cases=CASES, duration_s: float = 12.0) -> dict:
    figures = {f"{h}x{r}": case(h, r, duration_s) for h, r in cases}
    if plot is not None:
        plot_latency(figures, plot)
    return {"cases": figures}


def plot_latency(cases: dict[str, dict], path: str | Path) -> None:
    """Per case (`run`'s figures), the hand-to-command latency distribution of the cell against
    its floor, as the share of samples above each latency (log scale: the tail is what the
    targets are about)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 3.6), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, (name, c) in zip(axes, cases.items()):
        for label, style, colour in (("cell", "-", "C0"), ("floor", "--", "C1")):
            steps = c["latency_distribution"][label]
            if not steps:
                continue
            x, above = zip(*steps)
            n = c["latency_ms" if label == "cell" else "floor_latency_ms"]["n"]
            ax.step(x, above, style, color=colour, where="post", label=f"{label} (n={n})")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(1e-4, 1.0)
        ax.axhline(0.01, color="grey", lw=0.5)
        ax.axhline(0.001, color="grey", lw=0.5, ls=":")
        ax.set_title(f"{name} (hands x robots)")
        ax.set_xlabel("hand → command latency (ms)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("share of samples above")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_table(fig: dict) -> str:
    from cobotgear.provenance import describe

    lines = [
        describe(fig["provenance"]),
        "",
        "cell over Zenoh on loopback (hands x robots) against its floor (bare Zenoh, same traffic)",
        f"  {'case':>5}  {'load':>9}  {'states Hz':>9}  {'cmds Hz':>8}  "
        f"{'lat p50':>8}  {'p99':>7}  {'p99.9':>7}  {'floor p50':>9}  {'p99':>6}  "
        f"{'ratio p50':>9}  {'p99':>5}",
    ]
    for name, c in fig["cases"].items():
        lat = c["latency_ms"] or {}
        fl = c["floor_latency_ms"] or {}
        ra = c["latency_ratio"] or {}
        load = "-".join(str(x) for x in c["load_average"])
        lines.append(
            f"  {name:>5}  {load:>9}  {c['slowest_robot']['state_hz']:>9}  "
            f"{c['slowest_robot']['command_hz']:>8}  {lat.get('p50', '-'):>8}  "
            f"{lat.get('p99', '-'):>7}  {lat.get('p99.9', '-'):>7}  {fl.get('p50', '-'):>9}  "
            f"{fl.get('p99', '-'):>6}  {ra.get('p50', '-'):>9}  {ra.get('p99', '-'):>5}"
        )
    lines += [
        "  (rates: the slowest robot's; latency in ms, hand sample to the command that acted on it)",
        "",
        "CPU per message (µs), cell / floor = ratio; % of one core",
    ]
    for name, c in fig["cases"].items():
        parts = []
        for kind in SERVICE_KINDS:
            s, f = c["services"].get(kind), c["floor_services"].get(kind)
            if s is None or f is None:
                continue
            parts.append(
                f"{kind} {s['cpu_us_per_msg']}/{f['cpu_us_per_msg']} = "
                f"{c['cpu_per_msg_ratio'].get(kind, '-')} ({s['cpu_pct_of_core']}%)"
            )
        lines.append(f"  {name:>5}  " + "; ".join(parts))
        stops = c.get("protective_stops") or {}
        if stops:
            lines.append(
                "         protective stops: "
                + ", ".join(f"{k} {v}" for k, v in sorted(stops.items()))
            )
    return "\n".join(lines)
