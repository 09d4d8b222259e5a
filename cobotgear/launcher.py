"""`cobotgear up`: a whole cell as local processes on loopback, stopped cleanly.

The launcher's own Zenoh session is the hub: it listens on the advertised endpoint (default
tcp/127.0.0.1:7447) and every service connects to it as a peer, with multicast scouting off.
External clients connect to the same endpoint in client mode. The launcher watches the cell
(modes, ground truth) for the summary it prints at the end.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from common import keys
from common import messages as msg
from common.cell import CellConfig, service_config, with_table_values, write_cell
from common.config import check_range
from services.controller.service import ControllerConfig
from services.runtime.lifecycle import PARENT_ENV
from services.runtime.scheduling import REALTIME_ENV, SINGLE_THREADED, apply_realtime
from services.runtime.session import ZenohConfig, open_session

log = logging.getLogger("cobotgear.up")

# Stop order: sources first, then the controller (leaves zero commands), the supervisor,
# robot_io (stops its robot), the simulator last; telemetry flushes after everything.
STOP_ORDER = ("tracker", "controller", "supervisor", "robot_io", "sim", "telemetry")


@dataclass(frozen=True)
class UpConfig:
    """What `cobotgear up` runs: the cell (read from its file), and the launcher's choices.

    A choice left None keeps what the cell file says; a value set here is written into the cell
    file the services read (`out_dir/cell.toml`), so every process sees the same cell.
    """

    cell: CellConfig = field(default_factory=CellConfig)
    tracker: str = "synthetic"  # synthetic | replay | none (external clients publish the hands)
    replay_path: str | None = None
    task: str | None = None  # triangle | pickplace | idle | FILE; None: the file's [controller]
    duration_s: float | None = None  # None: until Ctrl-C
    rerun: tuple[str, ...] = ("none",)  # ("save", PATH) | ("serve",) | ("web",) | ("none",)
    seed: int | None = None  # synthetic humans' seed; None: the file's [tracker]
    out_dir: Path = Path("out")  # logs, robot_io statistics, the cell file the services read
    ready_timeout_s: float = 60.0
    hung_fail_s: float = 1.0  # a service hung this long makes `cobotgear up` exit 1
    health_period_s: float = 0.02  # how often the launcher looks
    hand_stale_s: float | None = None  # [freshness] hand_stale_s: a silent hand stops robots
    state_stale_s: float | None = None  # [freshness] state_stale_s: an old robot state stops the
    # robot (the controller's tighter limit moves with it, FreshnessConfig.with_flags)
    grpc_port: int | None = None  # telemetry, serve/web: the port a remote viewer connects to
    web_port: int | None = None  # telemetry, web: the web viewer's port

    def __post_init__(self) -> None:
        if self.tracker not in ("synthetic", "replay", "none"):
            raise ValueError(
                f"UpConfig.tracker = {self.tracker!r}: must be synthetic, replay or none"
            )
        if self.tracker == "replay" and not (self.replay_path and Path(self.replay_path).is_file()):
            raise ValueError(
                f"UpConfig.replay_path = {self.replay_path!r}: must be a recording file"
            )
        if self.duration_s is not None:
            check_range(self, "duration_s", 0.0, 1e7, "s", lo_open=True)
        for name in ("hand_stale_s", "state_stale_s"):
            if getattr(self, name) is not None:
                check_range(self, name, 0.0, 10.0, "s", lo_open=True)
        check_range(self, "ready_timeout_s", 0.0, 3600.0, "s", lo_open=True)
        check_range(self, "hung_fail_s", 0.0, 3600.0, "s", lo_open=True)
        check_range(self, "health_period_s", 0.0, 1.0, "s", lo_open=True)
        if self.seed is not None and (type(self.seed) is not int or not 0 <= self.seed < 2**63):
            raise ValueError(f"UpConfig.seed = {self.seed!r}: must be an int in [0, 2**63)")
        if (
            not self.rerun
            or self.rerun[0] not in ("save", "serve", "web", "none")
            or (self.rerun[0] == "save") != (len(self.rerun) == 2)
            or (self.rerun[0] != "save" and len(self.rerun) != 1)
        ):
            raise ValueError(
                f"UpConfig.rerun = {self.rerun!r}: must be save PATH, serve, web or none"
            )
        # The ranges are TelemetryConfig's, checked when the plan is; here only what uses them.
        for name, modes in (("grpc_port", ("serve", "web")), ("web_port", ("web",))):
            if getattr(self, name) is not None and self.rerun[0] not in modes:
                raise ValueError(
                    f"UpConfig.{name} = {getattr(self, name)!r}: only used with "
                    f"--rerun {' or '.join(modes)}"
                )

    @property
    def cell_path(self) -> Path:
        """The cell file every service of this cell reads."""
        return self.out_dir / "cell.toml"


def effective_cell(cfg: UpConfig) -> CellConfig:
    """The cell file's description with the launcher's choices written into its tables."""
    cell = cfg.cell
    if cfg.tracker == "synthetic":
        cell = with_table_values(cell, "tracker", source="synthetic", seed=cfg.seed)
    elif cfg.tracker == "replay":
        cell = with_table_values(
            cell, "tracker", source="replay", replay_path=cfg.replay_path, loop=True
        )
    if cfg.hand_stale_s is not None or cfg.state_stale_s is not None:
        # every reader of a limit reads it from [freshness]; the controller's tighter state
        # limit moves with the state limit (FreshnessConfig.with_flags)
        fresh = cell.freshness.with_flags(
            hand_stale_s=cfg.hand_stale_s, state_stale_s=cfg.state_stale_s
        )
        cell = with_table_values(cell, "freshness", **dataclasses.asdict(fresh))
    cell = with_table_values(cell, "controller", task=cfg.task)
    if cfg.rerun[0] != "none":
        cell = with_table_values(
            cell,
            "telemetry",
            rerun=cfg.rerun[0],
            save_path=cfg.rerun[1] if len(cfg.rerun) > 1 else None,
            grpc_port=cfg.grpc_port,
            web_port=cfg.web_port,
        )
    return cell


def viewer_lines(cfg: UpConfig) -> list[str]:
    """How to watch the cell from another machine, when telemetry serves it (serve/web)."""
    if cfg.rerun[0] not in ("serve", "web"):
        return []
    from services.telemetry.config import TelemetryConfig
    from services.telemetry.sinks import viewer_urls

    cell = effective_cell(cfg)
    tel = service_config(TelemetryConfig, cell, "telemetry", cell=cell)
    connect, web = viewer_urls(tel, socket.gethostname())
    lines = [f"viewer: rerun --connect {connect}"]
    if web is not None:
        lines.append(f"web viewer: {web}")
    return lines


@dataclass(frozen=True)
class Process:
    """One process of the cell: its kind, its instance id (as in its liveliness key), its argv."""

    kind: str
    instance: str
    argv: list[str]

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.instance}"

    @property
    def stream(self) -> str:
        """As in its Heartbeat's key: `kind/instance`."""
        return f"{self.kind}/{self.instance}"


# Processes the cell can go on without: telemetry only watches.
OPTIONAL = frozenset({"telemetry"})
# The summary lists this many contact onsets (hand, robot, link, the robot's mode, sim time).
CONTACTS_KEPT = 100


class Health:
    """Which services' loops have gone quiet: reported once when they hang and when they resume.

    A service whose Heartbeat (from its own loop) has not arrived for `hung_after_s` since one
    did is hung: a stopped (SIGSTOP) or stuck process, which its exit code would never show.
    A monitoring service (OPTIONAL: telemetry, whose loop may spend tens of milliseconds
    drawing) is hung after `monitoring_hung_after_s`, and its silence never fails the run.
    """

    def __init__(self, hung_after_s: float, monitoring_hung_after_s: float = 0.5) -> None:
        self.hung_ns = int(hung_after_s * 1e9)
        self.monitoring_hung_ns = int(monitoring_hung_after_s * 1e9)
        self.hung: Counter[str] = Counter()  # service -> times it hung
        self.now_hung: set[str] = set()
        self.gone: set[str] = set()  # optional processes that died
        self.longest_ns = 0  # the longest silence of a control-path service once heard

    def check(self, beats: dict[str, int], now_ns: int, expected: list[str]) -> None:
        for name in expected:
            last = beats.get(name)
            if last is None:
                continue
            monitoring = name.split("/")[0] in OPTIONAL
            quiet = now_ns - last > (self.monitoring_hung_ns if monitoring else self.hung_ns)
            if not monitoring:
                self.longest_ns = max(self.longest_ns, now_ns - last)
            if quiet and name not in self.now_hung:
                self.now_hung.add(name)
                self.hung[name] += 1
                log.error("%s hung: no heartbeat for %.0f ms", name, (now_ns - last) / 1e6)
            elif not quiet and name in self.now_hung:
                self.now_hung.discard(name)
                log.warning("%s is running again", name)


def check_plan(cfg: UpConfig) -> None:
    """Build every service's config from the cell as its process will: ValueError on the first
    bad value, before anything is started."""
    from services.clis import builders, parser

    cell = effective_cell(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_cell(cell, f"{tmp}/cell.toml")
        build = builders()
        for proc in plan(cfg):
            argv = [a if a != str(cfg.cell_path) else str(path) for a in proc.argv[3:]]
            build[proc.kind](parser().parse_args([proc.kind, *argv]))


def plan(cfg: UpConfig) -> list[Process]:
    """Every process of the cell, in start order, each reading `cfg.cell_path`.

    Instance ids are those each service's own config gives it from the cell file.
    """
    from services.robot_io.service import RobotIOConfig
    from services.sim.service import SimServiceConfig
    from services.supervisor.service import SupervisorConfig
    from services.telemetry.config import TelemetryConfig

    cell = effective_cell(cfg)
    py = [sys.executable, "-m"]
    cell_arg = ["--cell", str(cfg.cell_path)]
    stats = cfg.out_dir / "stats"
    procs = []
    backends = {cell.robot_table(r).get("backend", RobotIOConfig.backend) for r in cell.robot_names}
    if "sim" in backends:
        sim_id = service_config(SimServiceConfig, cell, "sim", cell=cell).sim_id
        procs.append(Process("sim", sim_id, py + ["services.sim", *cell_arg]))
    for r in cell.robots:
        stats_out = ["--stats-out", str(stats / f"{r.name}.json")]
        procs.append(
            Process(
                "robot_io",
                r.name,
                py + ["services.robot_io", *cell_arg, "--robot", r.name, *stats_out],
            )
        )
    shared = {"cell": cell, "control": cell.control, "freshness": cell.freshness}
    sup = service_config(SupervisorConfig, cell, "supervisor", **shared)
    procs.append(Process("supervisor", sup.id, py + ["services.supervisor", *cell_arg]))
    ctl = service_config(ControllerConfig, cell, "controller", **shared)
    procs.append(Process("controller", ctl.id, py + ["services.controller", *cell_arg]))
    if cfg.tracker != "none":
        for hand in cell.hands:
            procs.append(
                Process("tracker", hand, py + ["services.tracker", *cell_arg, "--hand", hand])
            )
    if cfg.rerun[0] != "none":
        tel = service_config(TelemetryConfig, cell, "telemetry", cell=cell)
        procs.append(Process("telemetry", tel.id, py + ["services.telemetry", *cell_arg]))
    return procs


@dataclass
class Watch:
    """What the launcher's hub session sees of the cell, for the summary."""

    modes: dict[str, dict[str, float]] = field(default_factory=dict)  # robot -> mode -> seconds
    _mode_since: dict[str, tuple[str, float]] = field(default_factory=dict)  # robot -> (mode, t)
    min_distance_m: float = math.inf
    contacts_driven: int = 0  # onsets while the arm is commanded: neither free-drive nor stopped
    contacts_freedrive: int = 0
    contacts_stopped: int = 0  # onsets in a protective stop: the arm held at zero, the hand came
    contact_onsets: list = field(default_factory=list)  # the first CONTACTS_KEPT, for the summary
    last_mode: dict[str, str] = field(default_factory=dict)
    stops: Counter = field(default_factory=Counter)  # protective stops by cause (onsets)
    heartbeat_ns: dict[str, int] = field(default_factory=dict)  # service/instance -> arrival
    tracker_status: dict[str, str] = field(default_factory=dict)  # hand -> its tracker's status
    _touching: set = field(default_factory=set)  # (hand, robot) pairs in contact now
    # Modes count from the cell being ready until its shutdown begins: the stop every robot
    # starts in ("no robot state yet") and those its trackers' exit causes are not stops.
    counting: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_mode(self, sample) -> None:
        try:
            m = msg.decode(sample.payload.to_bytes(), msg.RobotMode)
        except msg.DecodeError:
            return
        self.mode(m, time.monotonic())

    def mode(self, m: msg.RobotMode, now: float) -> None:
        with self.lock:
            if self.counting:
                # The supervisor puts a mode on every change and at least every 10 ms: time in
                # a mode is the time from its sample to the next.
                since = self._mode_since.get(m.robot)
                if since is not None:
                    self._add_time(m.robot, since, now)
                self._mode_since[m.robot] = (m.mode, now)
                last = self.last_mode.get(m.robot)
                if m.mode == "protective_stop" and last not in (None, "protective_stop"):
                    self.stops[self._stop_cause(m)] += 1
            self.last_mode[m.robot] = m.mode

    def count(self, on: bool, now: float | None = None) -> None:
        """Start (the cell is ready) or stop (its shutdown begins) counting modes."""
        now = time.monotonic() if now is None else now
        with self.lock:
            if not on:  # the time in the mode each robot is in now, up to here
                for robot, since in self._mode_since.items():
                    self._add_time(robot, since, now)
                self._mode_since.clear()
            self.counting = on

    def _add_time(self, robot: str, since: tuple[str, float], now: float) -> None:
        times = self.modes.setdefault(robot, {})
        times[since[0]] = times.get(since[0], 0.0) + now - since[1]

    def _stop_cause(self, m: msg.RobotMode) -> str:
        """A stop's cause; a silent hand whose tracker said it sees nothing is by design."""
        cause = m.cause or "unknown"
        if cause == "silent_hand" and self.tracker_status.get(m.hand or "", "").startswith(
            "silent"
        ):
            return "tracker_occlusion"
        return cause

    def on_health(self, sample) -> None:
        try:
            h = msg.decode(sample.payload.to_bytes(), msg.Heartbeat)
        except msg.DecodeError:
            return
        with self.lock:
            self.heartbeat_ns[h.stream()] = time.monotonic_ns()
            if h.service == "tracker":
                self.tracker_status[h.instance] = h.status

    def on_ground_truth(self, sample) -> None:
        try:
            g = msg.decode(sample.payload.to_bytes(), msg.GroundTruthReport)
        except msg.DecodeError:
            return
        self.ground_truth(g)

    def ground_truth(self, g: msg.GroundTruthReport) -> None:
        """Each (hand, robot) contact's onset, counted by the robot's mode at that moment."""
        with self.lock:
            if g.min_distance_m:
                self.min_distance_m = min(self.min_distance_m, min(g.min_distance_m))
            links: dict[tuple[str, str], str] = {}
            for c in g.contacts:  # deepest first: each pair's deepest link
                links.setdefault((c[0], c[1]), c[2])
            for hand, robot in links.keys() - self._touching:  # each (hand, robot) contact onset
                mode = self.last_mode.get(robot, "")
                if mode == "freedrive":
                    self.contacts_freedrive += 1
                elif mode == "protective_stop":
                    self.contacts_stopped += 1
                else:
                    self.contacts_driven += 1
                if len(self.contact_onsets) < CONTACTS_KEPT:
                    onset = {"hand": hand, "robot": robot, "link": links[hand, robot]}
                    self.contact_onsets.append(onset | {"mode": mode, "t_sim_s": g.t_sim_s})
            self._touching = set(links)


def _percentiles(values: list[float]) -> dict:
    if not values:
        return {}
    import numpy as np

    a = np.array(values)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "p99.9": float(np.percentile(a, 99.9)),
        "n": len(values),
    }


def summary(
    cfg: UpConfig, watch: Watch, codes: dict[str, int | None], hung: dict[str, int] | None = None
) -> dict:
    hung = hung or {}
    latency_ms: list[float] = []
    for r in cfg.cell.robots:
        path = cfg.out_dir / "stats" / f"{r.name}.json"
        if path.is_file():
            latency_ms += [x / 1e6 for x in json.loads(path.read_text()).get("latency_ns", [])]
    with watch.lock:
        modes = {r: {m: round(t, 3) for m, t in c.items()} for r, c in watch.modes.items()}
        out = {
            "collisions": watch.contacts_driven,
            "freedrive_contacts": watch.contacts_freedrive,
            "stopped_contacts": watch.contacts_stopped,
            "contact_onsets": list(watch.contact_onsets),
            "min_hand_robot_distance_m": None
            if math.isinf(watch.min_distance_m)
            else round(watch.min_distance_m, 4),
            "mode_time_s": modes,
            "latency_ms": _percentiles(latency_ms),
            "protective_stops": dict(watch.stops),
            "hung": hung,
            "exit_codes": codes,
        }
    return out


def format_summary(report: dict, cfg: UpConfig) -> str:
    lines = [
        "",
        "summary:",
        f"  collisions (contact while driven): {report['collisions']}",
        f"  contacts in free-drive:            {report['freedrive_contacts']}",
        f"  contacts in a protective stop:     {report['stopped_contacts']}",
        f"  minimum hand-robot distance:       {report['min_hand_robot_distance_m']} m",
    ]
    for robot, counts in report["mode_time_s"].items():
        total = sum(counts.values()) or 1
        share = ", ".join(f"{m} {100 * n / total:.1f}%" for m, n in sorted(counts.items()))
        lines.append(f"  {robot} time per mode:  {share}")
    lat = report["latency_ms"]
    if lat:
        lines.append(
            f"  hand-to-command latency: p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms "
            f"({lat['n']} commands)"
        )
    stops = report.get("protective_stops") or {}
    lines.append(
        "  protective stops by cause:         "
        + (", ".join(f"{c} {n}" for c, n in sorted(stops.items())) or "none")
    )
    if report.get("hung"):
        lines.append(
            "  services that hung:                "
            + ", ".join(f"{s} ({n}x)" for s, n in sorted(report["hung"].items()))
        )
    bad = {k: v for k, v in report["exit_codes"].items() if v != 0}
    lines.append("  every service exited 0" if not bad else f"  services exited badly: {bad}")
    if cfg.rerun[0] == "save":
        lines.append(f"  recording: {cfg.rerun[1]}  (open it with: .venv/bin/rerun {cfg.rerun[1]})")
    lines.append(f"  logs: {cfg.out_dir / 'logs'}/, summary: {cfg.out_dir / 'summary.json'}")
    return "\n".join(lines)


class Cell:
    """The running processes of one cell."""

    def __init__(self, cfg: UpConfig, procs: list[Process]) -> None:
        self.cfg = cfg
        self.plan = procs
        self.procs: list[tuple[Process, subprocess.Popen]] = []

    def start(self) -> None:
        logs = self.cfg.out_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        (self.cfg.out_dir / "stats").mkdir(parents=True, exist_ok=True)
        base = {**os.environ, "PYTHONUNBUFFERED": "1"}
        scheduling = effective_cell(self.cfg).scheduling
        for proc in self.plan:
            # What its kind is given: 0 (telemetry, a cell that asks for nothing) is ordinary
            # scheduling, though the launcher runs real-time. Every process of a cell that asks
            # starts without worker pools: it runs under the launcher's policy until its Node.
            env = {**base, REALTIME_ENV: str(scheduling.priority(proc.kind))}
            env[PARENT_ENV] = str(os.getpid())  # a launcher killed outright: they stop too
            if scheduling.realtime_priority:
                env.update(SINGLE_THREADED)
            # Own session: a Ctrl-C on the terminal reaches the launcher only, which then stops
            # the services in order. The child holds its own copy of the log's descriptor.
            with open(logs / f"{proc.name}.log", "w") as fh:
                p = subprocess.Popen(
                    proc.argv,
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    env=env,
                    start_new_session=True,
                )
            self.procs.append((proc, p))

    def dead(self, optional: bool | None = None) -> list[str]:
        """Processes that have exited; with `optional`, only those (not) in OPTIONAL."""
        return [
            f"{x.name} (exit {p.returncode})"
            for x, p in self.procs
            if p.poll() is not None and (optional is None or (x.kind in OPTIONAL) == optional)
        ]

    def stop(self, timeout_s: float = 10.0) -> dict[str, int | None]:
        codes: dict[str, int | None] = {}
        for kind in STOP_ORDER:
            group = [(x, p) for x, p in self.procs if x.kind == kind]
            for _, p in group:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for x, p in group:
                try:
                    codes[x.name] = p.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    p.kill()
                    codes[x.name] = p.wait()
        return codes


def wait_ready(session, cfg: UpConfig, cell: Cell, stop: threading.Event) -> bool:
    expected = {f"{x.kind}/{x.instance}" for x in cell.plan}
    deadline = time.monotonic() + cfg.ready_timeout_s
    alive: set[str] = set()
    while time.monotonic() < deadline and not stop.is_set():
        alive = set()
        for reply in session.liveliness().get(keys.all_alive(cfg.cell.cell), timeout=1.0):
            try:
                parsed = keys.parse(str(reply.ok.key_expr))
                alive.add("/".join(parsed.ids[1:]))
            except (ValueError, AttributeError):
                continue
        if expected <= alive:
            return True
        if cell.dead():
            log.error("a service died while starting: %s", ", ".join(cell.dead()))
            return False
        stop.wait(0.2)
    log.error(
        "services not ready after %.0f s: missing %s",
        cfg.ready_timeout_s,
        ", ".join(sorted(expected - alive)),
    )
    return False


def main(
    cfg: UpConfig, stop: threading.Event | None = None, on_ready=None, quiet: bool = False
) -> int:
    """Run the cell until `stop`, the duration, or a service dying; returns 0 when all was well."""
    if stop is None:
        from services.runtime.lifecycle import stop_on_signals

        stop = stop_on_signals()
    watch = Watch()
    cell_id = cfg.cell.cell
    procs = plan(cfg)
    effective = effective_cell(cfg)
    priority = effective.scheduling.realtime_priority
    if priority:
        # The launcher judges the services by their heartbeats and counts what the cell did:
        # left ordinary beside a busy process, it read them late and reported its own lateness
        # (every run exited 1 for a "hang" the supervisor never saw). One below the services, so
        # it never takes a core from them; the session's threads it starts inherit it.
        apply_realtime(log, str(max(1, priority - 1)))
    write_cell(effective, cfg.cell_path)
    sims = [x.instance for x in procs if x.kind == "sim"]
    with open_session(ZenohConfig("peer", listen=(cfg.cell.endpoint,))) as session:
        subs = [
            session.declare_subscriber(keys.robot_mode(cell_id, r.name), watch.on_mode)
            for r in cfg.cell.robots
        ]
        subs += [
            session.declare_subscriber(keys.sim_ground_truth(cell_id, s), watch.on_ground_truth)
            for s in sims
        ]
        subs.append(session.declare_subscriber(keys.all_health(cell_id), watch.on_health))
        health = Health(effective.freshness.launcher_hung_after_s)
        cell = Cell(cfg, procs)
        cell.start()
        ok = wait_ready(session, cfg, cell, stop)
        if ok and not quiet:
            print(
                f"cell {cell_id} up: {len(cfg.cell.robots)} robot(s), {len(cfg.cell.hands)} "
                f"hand(s), tracker {cfg.tracker}; cell file {cfg.cell_path}",
                flush=True,
            )
            print(f"external clients: connect in client mode to {cfg.cell.endpoint}", flush=True)
            for line in viewer_lines(cfg):
                print(line, flush=True)
        if ok:
            watch.count(True)
            if on_ready is not None:
                on_ready()
            t_end = None if cfg.duration_s is None else time.monotonic() + cfg.duration_s
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                dead = cell.dead(optional=False)
                if dead:
                    log.error("service died: %s", ", ".join(dead))
                    ok = False
                    break
                for gone in cell.dead(optional=True):
                    if gone not in health.gone:
                        health.gone.add(gone)
                        log.error("%s died; it is monitoring only, the cell goes on", gone)
                with watch.lock:
                    beats = dict(watch.heartbeat_ns)
                health.check(beats, time.monotonic_ns(), [p.stream for p in procs])
                stop.wait(cfg.health_period_s)
        watch.count(False)
        codes = cell.stop()
        for sub in subs:
            sub.undeclare()
    report = summary(cfg, watch, codes, dict(health.hung))
    (cfg.out_dir / "summary.json").write_text(json.dumps(report, indent=2))
    if not quiet:
        print(format_summary(report, cfg), flush=True)
    optional = {x.name for x in procs if x.kind in OPTIONAL}
    fine = all(c == 0 for name, c in codes.items() if name not in optional or c is not None)
    # A loop stalled for a moment by a loaded host is reported; one stopped this long fails.
    return 0 if ok and fine and health.longest_ns < cfg.hung_fail_s * 1e9 else 1
