"""The cell in containers: the compose files are the cell file's, and the cell runs on a real engine.

First without an engine: the committed compose files are what `cobotgear compose` writes from
their cell files, their YAML means what the generator meant, and every container runs the very
process `cobotgear up` would run, with the same config once parsed by the service's own command
line.

Then on a real Docker engine: the images are built from this tree (deploy/docker/build.sh,
cached, under a name of this tree's own), and the committed docker-compose.yml is brought up with
the router from the project's image (docker-compose.local-router.yml: no eclipse/zenoh here) and
an override of this test that mounts a cell file of four hands (the committed one lists one)
and staleness limits for a loaded host.
The trackers start scaled to 0, so hand3 is free for an intruder of the test's own. A checker
joins through the router's published port as an external client would. In CI a missing engine
fails; elsewhere it skips.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
import zenoh

from cobotgear import compose as gen
from cobotgear.cli import build_parser
from cobotgear.launcher import effective_cell, plan
from common import keys
from common import messages as msg
from common.cell import dump_cell, load_cell, with_table_values, write_cell
from services.clis import builders
from services.runtime.publish import source_of
from services.runtime.session import ZenohConfig
from tests.infra import require
from tests.support.net import free_endpoint

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "docker-compose.yml"
LOCAL_ROUTER = ROOT / "docker-compose.local-router.yml"
CELLS = {  # committed compose file -> the cell file it is generated from
    "docker-compose.yml": "deploy/cell.toml",
    "docker-compose.ur.yml": "deploy/ur10/cell.toml",
}
OVER = {"docker-compose.ur.yml": "deploy/cell.toml"}  # an override: of the compose file of this
HOST = "192.0.2.10"  # a robot address in the tests' configs (TEST-NET-1, never reached)
STILL_RAD_S = 1e-3  # a joint slower than this stands still
MOVING_RAD_S = 0.02  # a joint faster than this moves
STOP_WITHIN_S = 1.0  # a killed control service's arm stands still this soon (watchdogs: 0.1 s)
HANDS = ("hand0", "hand1", "hand2", "hand3")  # the engine test's cell: hand3 for the intruder
# The engine test's cell runs beside other work on 2 cores (load 10-25 measured while it ran):
# its staleness limits are raised, as docs/method.md advises for a loaded PC, so that late samples
# do not stop the arm so often that it never reaches a goal. The limits still hold: a killed
# service's silence stops the arm within them.
LOADED_HOST = {
    "freshness": {
        "hand_stale_s": 0.25,
        "state_stale_s": 0.25,
        "controller_state_stale_s": 0.25,
        "mode_stale_s": 0.25,
        "watchdog_s": 0.1,
        "observation_stale_s": 0.25,
        "hung_after_s": 1.0,
    },
}


# --- the files, without an engine ----------------------------------------------------------------


@pytest.mark.parametrize("name", CELLS)
def test_the_committed_compose_files_are_what_the_generator_writes(name, monkeypatch):
    monkeypatch.chdir(ROOT)  # the files' mounts are relative to the repository
    over = f" --over {OVER[name]}" if name in OVER else ""
    for path, text in gen.files(CELLS[name], name, OVER.get(name)).items():
        assert path.read_text() == text, (
            f"{path} is stale: run `cobotgear compose --cell {CELLS[name]}{over} --out {name}`"
        )


def test_compose_check_names_a_stale_file_and_writing_mends_it(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "docker-compose.yml"
    argv = ["--cell", "deploy/cell.toml", "--out", str(out)]
    assert gen.main([*argv, "--check"]) == 1
    assert capsys.readouterr().out.splitlines() == [
        f"{p}: differs from what `cobotgear compose --cell deploy/cell.toml` writes"
        for p in (out, tmp_path / "docker-compose.local-router.yml")
    ]
    assert gen.main(argv) == 0
    assert gen.main([*argv, "--check"]) == 0
    assert (tmp_path / "docker-compose.local-router.yml").is_file()


@pytest.mark.parametrize("name", CELLS)
def test_the_yaml_written_means_the_generators_document(name, monkeypatch):
    monkeypatch.chdir(ROOT)
    base = gen.compose(load_cell(CELLS[name]), f"./{CELLS[name]}")
    assert yaml.safe_load(base.text()) == base.doc
    local = gen.local_router(base)
    assert yaml.safe_load(local.text()) == local.doc
    if name in OVER:
        default = gen.compose(load_cell(OVER[name]), f"./{OVER[name]}")
        over = gen.override(default, base, "header")
        assert yaml.safe_load(over.text()) == over.doc


def test_an_override_the_merge_cannot_express_is_refused():
    """A compose override adds to a mapping and cannot take a key away: an override whose merge
    would keep a setting of the base that the cell lacks is refused by name."""
    cell = load_cell(ROOT / "deploy/cell.toml")
    base = gen.compose(cell, "./cell.toml")
    other = gen.compose(cell, "./other.toml")
    del other.doc["services"]["supervisor"]["environment"]["PYTHONUNBUFFERED"]
    with pytest.raises(ValueError) as e:
        gen.override(base, other, "header")
    assert str(e.value) == (
        "service supervisor: layered over the base its environment would not be this cell's: "
        "write a whole file"
    )


def _cells(tmp_path: Path) -> dict[str, Path]:
    """The committed cell files, and one of two robots and three hands, and a UR cell with its
    address in the file."""
    big = load_cell(ROOT / "deploy/cell.toml").with_counts(2, 3)
    ur = load_cell(ROOT / "deploy/ur10/cell.toml")
    ur = dataclasses.replace(ur, robot_options={"robot0": {"backend": "ur", "host": HOST}})
    return {
        "default": ROOT / "deploy/cell.toml",
        "two-robots-three-hands": write_cell(big, tmp_path / "big.toml"),
        "ur": write_cell(ur, tmp_path / "ur.toml"),
    }


@pytest.mark.parametrize("which", ["default", "two-robots-three-hands", "ur"])
def test_every_container_runs_the_process_cobotgear_up_runs_with_its_config(which, tmp_path):
    """Compose and `cobotgear up` cannot disagree: the same processes, and each container's
    command, parsed by the service's own command line against the mounted cell file, builds the
    config the launcher's process builds (but for the network, which differs by design)."""
    cell_path = _cells(tmp_path)[which]
    cell = load_cell(cell_path)
    up = gen.up_config(cell)
    doc = gen.compose(cell, "./cell.toml").doc
    services = {k: v for k, v in doc["services"].items() if k != "router"}
    procs = plan(up)
    # the same processes: one container per process, the trackers one service scaled
    expected = Counter(p.kind for p in procs)
    got = Counter()
    for svc in services.values():
        got[svc["command"][0]] += svc.get("scale", 1)
    assert got == expected
    assert {gen.service_name(p.kind, p.instance) for p in procs} == set(services)
    # the same configs
    build = builders()
    launcher_cell = write_cell(effective_cell(up), tmp_path / "effective.toml")

    def config(kind: str, argv: list[str], path: Path):
        argv = [str(path) if a in (gen.CELL_IN_IMAGE, str(up.cell_path)) else a for a in argv]
        return build[kind](build_parser().parse_args([kind, *argv]))

    for proc in procs:
        svc = services[gen.service_name(proc.kind, proc.instance)]
        command = [HOST if a.startswith("${COBOTGEAR_") else a for a in svc["command"]]
        mine = config(proc.kind, command[1:], cell_path)
        theirs = config(proc.kind, proc.argv[3:], launcher_cell)
        assert mine.zenoh == ZenohConfig("client", (gen.ROUTER,))
        differ = {"zenoh", "cell", "stats_out"}  # the network, the launcher's own files
        if proc.kind == "tracker":
            assert mine.hand == "auto" and mine.claim_file == gen.CLAIM_FILE
            differ |= {"hand", "claim_file"}
        assert _fields(mine, differ) == _fields(theirs, differ), proc.name
        for what in ("cell", "robots", "hands", "robot_options"):
            assert getattr(mine.cell, what) == getattr(theirs.cell, what)


def _fields(cfg, skip: set[str]) -> dict:
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name not in skip}


def test_a_ur_robot_takes_its_address_from_the_environment():
    doc = gen.compose(load_cell(ROOT / "deploy/ur10/cell.toml"), "./c.toml").doc
    assert "sim" not in doc["services"]
    command = doc["services"]["robot_io-robot0"]["command"]
    assert command[command.index("--host") + 1] == (
        "${COBOTGEAR_ROBOT0_HOST:?set COBOTGEAR_ROBOT0_HOST to robot0's address}"
    )


@pytest.mark.parametrize(
    "files",
    [
        ["docker-compose.yml"],
        ["docker-compose.yml", "docker-compose.local-router.yml"],
        ["docker-compose.yml", "docker-compose.ur.yml"],
        # URSim's image is not here
        ["docker-compose.yml", "docker-compose.ur.yml", "docker-compose.ursim.yml"],
    ],
)
def test_docker_compose_reads_every_file_and_override(files):
    require(shutil.which("docker-compose") is not None, "docker-compose is not installed")
    env = {**os.environ, "COBOTGEAR_ROBOT0_HOST": "ursim"}
    r = _run("docker-compose", *(a for f in files for a in ("-f", f)), "config", "-q", env=env)
    assert r.returncode == 0, r.stderr


def _compose_config(files: list[str]) -> dict:
    """What docker compose makes of `files` layered in that order (`config`: no engine)."""
    require(shutil.which("docker-compose") is not None, "docker-compose is not installed")
    env = {**os.environ, "COBOTGEAR_ROBOT0_HOST": HOST, "COBOTGEAR_IMAGE": "cobotgear"}
    r = _run("docker-compose", *(a for f in files for a in ("-f", f)), "config", env=env)
    assert r.returncode == 0, r.stderr
    return yaml.safe_load(r.stdout)


@pytest.mark.parametrize(
    "files",
    [
        ["docker-compose.yml", "docker-compose.local-router.yml", "docker-compose.ur.yml"],
        ["docker-compose.yml", "docker-compose.ur.yml", "docker-compose.local-router.yml"],
        ["docker-compose.yml", "docker-compose.ur.yml"],
    ],
    ids=["local-router-then-ur", "ur-then-local-router", "ur"],
)
def test_the_ur_and_local_router_overrides_combine_and_mean_what_they_say(files, monkeypatch):
    """Layered over docker-compose.yml, the UR override runs the UR cell's processes — robot_io
    driving the arm at its address, every container reading the UR cell file, no simulator and
    no simulated person — with the router of the local-router override where it is given,
    whichever comes first, and eclipse/zenoh where it is not."""
    monkeypatch.chdir(ROOT)
    merged = _compose_config(files)["services"]
    ur = gen.compose(load_cell(CELLS["docker-compose.ur.yml"]), "./deploy/ur10/cell.toml").doc
    running = {name for name, svc in merged.items() if svc.get("scale", 1) != 0}
    assert running == set(ur["services"])
    assert {name: merged[name]["scale"] for name in set(merged) - running} == {
        "sim": 0,
        "tracker": 0,
    }
    cell_mount = f"{ROOT / 'deploy/ur10/cell.toml'}:{gen.CELL_IN_IMAGE}:ro"
    local = "docker-compose.local-router.yml" in files
    for name in running - {"router"}:
        svc, want = merged[name], ur["services"][name]
        command = [HOST if a.startswith("${COBOTGEAR_ROBOT0_HOST") else a for a in want["command"]]
        assert svc["command"] == command, name
        assert svc["volumes"] == [cell_mount], name
        assert svc["healthcheck"]["test"] == want["healthcheck"]["test"], name
        assert svc["image"] == want["image"].replace("${COBOTGEAR_IMAGE:-cobotgear}", "cobotgear")
        condition = "service_healthy" if local else "service_started"
        assert svc["depends_on"]["router"] == {"condition": condition}, name
        assert set(svc["depends_on"]) - {"router"} <= set(merged) - running, name  # none runs
    robot_io = merged["robot_io-robot0"]
    assert robot_io["command"][-2:] == ["--host", HOST]
    assert robot_io["cap_add"] == ["SYS_NICE"] and robot_io["ulimits"] == {"rtprio": 99}
    router = merged["router"]
    if local:
        assert (router["image"], router["command"][0]) == ("cobotgear:control", "router")
        assert "healthcheck" in router
    else:
        assert router["image"] == gen.ROUTER_IMAGE and "healthcheck" not in router


def test_a_replay_cell_is_refused_by_name():
    cell = load_cell(ROOT / "deploy/cell.toml")
    replay = dataclasses.replace(cell, tables={**cell.tables, "tracker": {"source": "replay"}})
    with pytest.raises(ValueError) as e:
        gen.up_config(replay)
    assert str(e.value) == (
        "[tracker] source = 'replay': compose runs synthetic trackers, or none for hardware "
        "trackers; replay a recording with `cobotgear up --tracker replay FILE`"
    )


# --- on a real engine ----------------------------------------------------------------------------


def _run(*argv: str, env=None, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def _engine() -> tuple[bool, str]:
    if shutil.which("docker") is None or shutil.which("docker-compose") is None:
        return False, "docker and docker-compose are not installed"
    r = _run("docker", "info", "--format", "{{.ServerVersion}}", timeout=30)
    if r.returncode != 0:
        return False, f"no Docker engine: {r.stderr.strip()[:200]}"
    return True, ""


def _until(pred, timeout_s: float, what: str, period_s: float = 0.5):
    """Poll `pred` (an observable: a container's state, a sample) until it is truthy."""
    deadline, quiet = time.monotonic() + timeout_s, threading.Event()
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not after {timeout_s:g} s")
        quiet.wait(period_s)


class Stream:
    """Every sample of one key: (arrival, putting session, message), decoded off nothing."""

    def __init__(self, session: zenoh.Session, key: str, kind: type) -> None:
        self.kind, self.items = kind, []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            m = msg.decode(sample.payload.to_bytes(), self.kind)
        except msg.DecodeError:
            return
        source = source_of(sample)
        with self.cond:
            self.items.append((time.monotonic(), source[0] if source else None, m))
            self.cond.notify_all()

    def wait(self, pred, timeout_s: float, after: float = 0.0):
        """The first (arrival, source, message) after `after` with pred(message, source)."""
        with self.cond:
            found: list = []

            def match() -> bool:
                found[:] = [x for x in self.items if x[0] > after and pred(x[2], x[1])][:1]
                return bool(found)

            assert self.cond.wait_for(match, timeout_s), (
                f"no such {self.kind.__name__} in {timeout_s:g} s ({len(self.items)} samples)"
            )
            return found[0]

    def since(self, t0: float, t1: float = float("inf")) -> list:
        with self.cond:
            return [x for x in self.items if t0 < x[0] <= t1]

    def close(self) -> None:
        self.sub.undeclare()


def _moving(j: msg.SimJoints) -> bool:
    return max(abs(v) for v in j.dq) > MOVING_RAD_S


def _still(j: msg.SimJoints) -> bool:
    return max(abs(v) for v in j.dq) < STILL_RAD_S


@dataclasses.dataclass
class Cell:
    compose: list[str]
    env: dict[str, str]
    session: zenoh.Session
    project: str

    def run(self, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
        return _run(*self.compose, *args, env=self.env, timeout=timeout)

    def containers(self, service: str | None = None) -> list[str]:
        labels = [f"label=com.docker.compose.project={self.project}"]
        if service:
            labels.append(f"label=com.docker.compose.service={service}")
        args = [a for label in labels for a in ("--filter", label)]
        return _run("docker", "ps", "-a", "--format", "{{.Names}}", *args).stdout.split()

    def inspect(self, name: str, fmt: str) -> str:
        return _run("docker", "inspect", "--format", fmt, name).stdout.strip()

    def healthy(self, service: str | None = None) -> bool:
        names = self.containers(service)
        fmt = "{{if .State.Health}}{{.State.Health.Status}}{{end}}"
        return bool(names) and all(self.inspect(n, fmt) in ("healthy", "") for n in names)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    ok, why = _engine()
    require(ok, why)
    image = "cobotgear-test-" + hashlib.sha1(str(ROOT).encode()).hexdigest()[:8]
    env = {**os.environ, "COBOTGEAR_IMAGE": image}
    t0 = time.monotonic()
    build = _run(str(ROOT / "deploy/docker/build.sh"), env=env, timeout=3600)
    assert build.returncode == 0, build.stderr[-3000:]
    print(f"\nimages built in {time.monotonic() - t0:.0f} s:\n{build.stdout.strip()}")
    # the committed compose file, a cell file of four hands mounted over the committed one
    tmp = tmp_path_factory.mktemp("compose")
    four = dataclasses.replace(load_cell(ROOT / "deploy/cell.toml"), hands=HANDS)
    for table, values in LOADED_HOST.items():
        four = with_table_values(four, table, **values)
    (tmp / "cell.toml").write_text(dump_cell(four))
    (tmp / "cell.toml").chmod(0o644)
    mount = f"{tmp / 'cell.toml'}:{gen.CELL_IN_IMAGE}:ro"
    override = {
        "version": "2.4",
        "services": {
            name: {"volumes": [mount]}
            for name, svc in yaml.safe_load(COMPOSE.read_text())["services"].items()
            if svc.get("volumes") and name != "router"
        },
    }
    (tmp / "four-hands.yml").write_text(yaml.safe_dump(override))
    router_ep, rerun_ep = free_endpoint(), free_endpoint()
    env |= {
        "COBOTGEAR_ROUTER_PORT": router_ep.rsplit(":", 1)[1],
        "COBOTGEAR_RERUN_PORT": rerun_ep.rsplit(":", 1)[1],
    }
    project = f"cgtest{os.getpid()}"
    files = ["-f", str(COMPOSE), "-f", str(LOCAL_ROUTER), "-f", str(tmp / "four-hands.yml")]
    compose = ["docker-compose", "-p", project, *files]
    t0 = time.monotonic()
    up = _run(*compose, "up", "-d", "--scale", "tracker=0", env=env)
    session = None
    try:
        assert up.returncode == 0, up.stderr[-3000:]
        print(f"compose up -d in {time.monotonic() - t0:.1f} s (it waits for the router's health)")
        z = ZenohConfig("client", (router_ep,), connect_timeout_s=60.0)
        session = zenoh.open(z.to_zenoh())
        yield Cell(compose, env, session, project)
    finally:
        logs = _run(*compose, "logs", "--no-color", "--tail", "15", env=env)
        print(logs.stdout[-8000:])
        _run(*compose, "down", "-t", "10", env=env)  # again, if a test failed before its own
        if session is not None:
            session.close()


def test_every_service_becomes_healthy(cell):
    t0 = time.monotonic()
    _until(cell.healthy, 240.0, "every container healthy", period_s=1.0)
    print(f"every container healthy {time.monotonic() - t0:.0f} s after `up` returned")
    running = cell.run("ps", "--services", "--filter", "status=running").stdout.split()
    assert set(running) == {
        "router",
        "sim",
        "robot_io-robot0",
        "supervisor",
        "controller",
        "telemetry",
    }
    # what a probe says is kept by Docker
    name = cell.containers("robot_io-robot0")[0]
    assert "robot_io/robot0: healthy" in cell.inspect(name, "{{json .State.Health.Log}}")


def test_robot_states_flow_through_the_router_to_an_external_client(cell):
    states = Stream(cell.session, keys.robot_state("cell0", "robot0"), msg.RobotState)
    try:
        t0 = time.monotonic()
        states.wait(lambda m, s: m.seq >= 0, 60.0)
        first = states.items[0][0]
        _until(lambda: len(states.since(first)) >= 500, 60.0, "500 robot states")
        print(f"500 robot states in {time.monotonic() - t0:.1f} s")
        seqs = [m.seq for _, _, m in states.since(0.0)]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), "states out of order"
    finally:
        states.close()


def test_goals_are_reached(cell):
    goals = Stream(cell.session, keys.robot_goal("cell0", "robot0"), msg.RobotGoal)
    try:
        _, _, g = goals.wait(lambda m, s: True, 60.0)
        for k in (1, 2):  # the triangle's next two corners (`index` counts reached ones)
            goals.wait(lambda m, s, k=k: m.index >= g.index + k, 60.0)
    finally:
        goals.close()


@pytest.mark.parametrize(
    ("service", "key", "kind"),
    [
        ("controller", keys.joint_velocity_cmd("cell0", "robot0"), msg.JointVelocityCommand),
        ("robot_io-robot0", keys.sim_joint_cmd("cell0", "robot0"), msg.SimCommand),
    ],
)
def test_a_killed_control_service_stops_the_arm_and_its_restart_waits_for_fresh_data(
    cell, service, key, kind
):
    joints = Stream(cell.session, keys.sim_joints("cell0", "robot0"), msg.SimJoints)
    out = Stream(cell.session, key, kind)
    try:
        joints.wait(lambda m, s: _moving(m), 60.0)
        out.wait(lambda m, s: True, 10.0)
        before = {s for _, s, _ in out.since(0.0)}
        name = cell.containers(service)[0]
        restarts = int(cell.inspect(name, "{{.RestartCount}}"))
        # a crash: every process of the container but its init killed, which then exits 137
        t_exec = time.monotonic()
        kill = _run(
            "docker",
            "exec",
            name,
            "python3",
            "-c",
            "import os, signal; os.kill(-1, signal.SIGKILL)",
        )
        t_kill = time.monotonic()  # the kill happened between t_exec and now
        assert kill.returncode in (0, 137), kill.stderr
        t_new, _, _ = out.wait(lambda m, s: s not in before, 120.0, after=t_kill)
        print(f"{service} restarted by Docker: first output {t_new - t_kill:.1f} s after the kill")
        # the arm stops once the last command sent before the kill has timed out (robot_io's
        # watchdog, the simulator's command timeout), and stays still until the restarted
        # service puts its first output: nothing moved it on the killed one's old data
        down = joints.since(t_exec, t_new)
        last_moving = max((i for i, (_, _, j) in enumerate(down) if not _still(j)), default=-1)
        assert last_moving < len(down) - 1, "the arm never stood still"
        t_still = down[last_moving + 1][0]
        print(
            f"{service} killed (docker exec took {t_kill - t_exec:.2f} s): the arm still "
            f"{1e3 * (t_still - t_kill):.0f} ms after"
        )
        assert t_still - t_kill < STOP_WITHIN_S, (
            f"the arm moved {t_still - t_kill:.3f} s after {service} was killed"
        )
        joints.wait(lambda m, s: _moving(m), 60.0, after=t_new)  # then it follows its task
        assert int(cell.inspect(name, "{{.RestartCount}}")) == restarts + 1
    finally:
        joints.close()
        out.close()


class Intruder:
    """An external client publishing hand3 where the test puts it, at 250 Hz, at most 1.5 m/s
    (a plausible hand), until closed."""

    def __init__(self, session: zenoh.Session, p: tuple[float, float, float]) -> None:
        self.session, self.p, self.target = session, p, p
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        seq, dt = 0, 0.004
        key = keys.hand_pose("cell0", "hand3")
        while not self.stop.is_set():
            step = [t - p for t, p in zip(self.target, self.p)]
            d = max(1e-9, sum(x * x for x in step) ** 0.5)
            k = min(1.0, 1.5 * dt / d)
            self.p = tuple(p + k * x for p, x in zip(self.p, step))
            pose = msg.HandPose(
                "hand3", self.p, None, True, "intruder", seq=seq, t_ns=time.time_ns()
            )
            self.session.put(key, msg.encode(pose))
            seq += 1
            self.stop.wait(dt)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)


FAR = (0.0, 2.5, 1.2)  # out of every robot's reach


@pytest.fixture(scope="module")
def intruder(cell):
    hand = Intruder(cell.session, FAR)
    yield hand
    hand.close()


def test_an_intruding_hand_changes_the_mode(cell, intruder):
    states = Stream(cell.session, keys.robot_state("cell0", "robot0"), msg.RobotState)
    modes = Stream(cell.session, keys.robot_mode("cell0", "robot0"), msg.RobotMode)
    try:
        modes.wait(lambda m, s: m.mode == "position", 60.0)
        _, _, state = states.wait(lambda m, s: True, 10.0)
        tcp = state.tcp_p
        intruder.target = (tcp[0], tcp[1], tcp[2] + 0.05)  # onto the TCP from above
        t, _, m = modes.wait(lambda m, s: m.mode != "position" and m.hand == "hand3", 30.0)
        print(f"hand3 at the TCP: {m.mode} ({m.reason})")
        intruder.target = FAR
        modes.wait(lambda m, s: m.mode == "position", 30.0, after=t)
    finally:
        states.close()
        modes.close()


def test_scale_tracker_to_three_gives_three_hands(cell, intruder):
    poses = Stream(cell.session, keys.all_hand_poses("cell0"), msg.HandPose)
    try:
        t0 = time.monotonic()
        up = cell.run("up", "-d", "--no-recreate", "--scale", "tracker=3")
        assert up.returncode == 0, up.stderr[-3000:]
        assert len(cell.containers("tracker")) == 3

        def enough() -> bool:
            n = Counter(m.hand for _, _, m in poses.since(t0))
            return all(n[h] >= 250 for h in HANDS)

        _until(enough, 120.0, "a second of poses of each hand")
        print(f"three trackers publishing {time.monotonic() - t0:.0f} s after scaling")
        sources: dict[str, set] = {h: set() for h in HANDS}
        for _, s, m in poses.since(t0):
            sources[m.hand].add(s)
        assert all(len(s) == 1 for s in sources.values()), sources  # one publisher per hand
        assert len({next(iter(sources[h])) for h in HANDS[:3]}) == 3  # three trackers
        _until(lambda: cell.healthy("tracker"), 60.0, "the trackers healthy", period_s=1.0)
    finally:
        poses.close()


def test_down_leaves_every_robot_stopped(cell, intruder):
    joints = Stream(cell.session, keys.sim_joints("cell0", "robot0"), msg.SimJoints)
    commands = Stream(cell.session, keys.sim_joint_cmd("cell0", "robot0"), msg.SimCommand)
    try:
        joints.wait(lambda m, s: _moving(m), 60.0)  # down while the arm moves
        # what robot_io and the sim say as they stop, for a failure's message
        said = subprocess.Popen(
            [*cell.compose, "logs", "-f", "--no-color", "robot_io-robot0", "sim"],
            cwd=ROOT,
            env=cell.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        t0 = time.monotonic()
        down = cell.run("down", "-t", "10")
        print(f"compose down in {time.monotonic() - t0:.1f} s")
        try:
            log = said.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:
            said.kill()
            log = said.communicate()[0]
        last_said = [ln for ln in log.splitlines() if "stop" in ln or "free-drive" in ln][-12:]
        gone = cell.containers() == []
        if down.returncode != 0 and gone and "has active endpoints" in down.stderr:
            # Every container stopped and removed, and the engine still holding an endpoint on
            # the project's network, with no container on it (seen once in CI, Docker 20.10: a
            # `docker network rm` afterwards failed the same way). The engine's leftover, not
            # the cell's: said, and what this test is about checked below.
            print(f"compose down: {down.stderr.strip().splitlines()[-1]}")
        else:
            assert down.returncode == 0, down.stderr[-3000:]
        assert gone
        t_end, _, last_cmd = commands.items[-1]
        assert last_cmd.dq == (0.0,) * 6 and not last_cmd.freedrive, (
            [
                (round(t - t_end, 3), m.seq, m.freedrive, max(map(abs, m.dq)))
                for t, _, m in commands.items[-8:]
            ],
            last_said,
        )
        _, _, last = joints.items[-1]
        assert _still(last), (
            [
                (round(m.t_sim_s, 3), round(max(abs(v) for v in m.dq), 5))
                for _, _, m in joints.items[-8:]
            ],
            last_said,
        )
    finally:
        joints.close()
        commands.close()
