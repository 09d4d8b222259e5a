"""The live cell a case runs on (`cobotgear up` in a subprocess) and the recorder of its streams."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cobotgear.faults.cases import Case
from cobotgear.faults.config import SIM_ID, S
from cobotgear.helper_process import client_session
from common import keys
from common import messages as msg
from services.runtime.lifecycle import PARENT_ENV


def _proc_state(pid: int) -> str | None:
    """The state letter of `pid` (R, S, T, Z, ...), None if there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[0]


def _services_of(pid: int) -> dict[str, tuple[int, str]]:
    """The launcher's children by kind (robot_io, sim, ...): (pid, its command line)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (d / "cmdline").read_bytes().rstrip(b"\0").split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid != pid or b"-m" not in argv:
            continue
        module = argv[argv.index(b"-m") + 1].decode()
        if module.startswith("services."):
            out[module.split(".")[1]] = (int(d.name), "\0".join(a.decode() for a in argv))
    return out


class LiveCell:
    """`cobotgear up` in a subprocess of its own session, its output kept line by line."""

    def __init__(self, case_dir: Path, cell_path: Path, case: Case, ready_timeout_s: float):
        argv = [
            sys.executable,
            "-m",
            "cobotgear.cli",
            "up",
            "--cell",
            str(cell_path),
            "--tracker",
            "synthetic" if case.tracker == "real" else "none",
            "--task",
            case.task,
            "--out",
            str(case_dir),
        ]
        if case.telemetry:
            argv += ["--rerun", "save", str(case_dir / "cell.rrd")]
        self.lines: list[tuple[int, str]] = []  # (monotonic ns, line)
        self.proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            # the cell stops should this harness be killed (services.runtime.lifecycle)
            env={**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid())},
        )
        self.exit_ns: int | None = None
        self._up = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + ready_timeout_s
        while not self._up.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(
                    "the cell did not come up:\n" + "\n".join(t for _, t in self.lines[-30:])
                )
        self.services = _services_of(self.proc.pid)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append((time.monotonic_ns(), line.rstrip("\n")))
            if line.startswith("cell ") and " up: " in line:
                self._up.set()
        self.proc.wait()
        self.exit_ns = time.monotonic_ns()

    def pid(self, kind: str) -> int:
        if kind not in self.services:
            raise RuntimeError(f"no {kind} process in this cell ({', '.join(self.services)})")
        return self.services[kind][0]

    def exit_after_s(self, t_ns: int) -> float | None:
        if self.proc.poll() is None:
            return None
        self._reader.join(5.0)
        return None if self.exit_ns is None else (self.exit_ns - t_ns) / S

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGCONT every service (one may be stopped), SIGINT the launcher, kill what is left."""
        for pid, argv in getattr(self, "services", {}).values():
            if _same_process(pid, argv):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for pid, argv in getattr(self, "services", {}).values():
            if not ended(pid, argv):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        self._reader.join(5.0)


def ended(pid: int, argv: str) -> bool:
    """The process `pid` running `argv` has ended (gone, a zombie, or the pid reused)."""
    return _proc_state(pid) in (None, "Z") or not _same_process(pid, argv)


def _same_process(pid: int, argv: str) -> bool:
    """`pid` still runs the command line `argv` (not a process that reused the pid)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().rstrip(b"\0").decode() == argv
    except OSError:
        return False


class Recorder:
    """Every sample of the streams a case is measured by, stamped with its arrival time.

    The callbacks only stamp and keep the payload; decoding happens after the case.
    """

    def __init__(self, endpoint: str, cell: str, robot: str) -> None:
        self.session = client_session(endpoint)
        self.streams: dict[str, tuple[type[msg.WireMessage], list[tuple[int, bytes]]]] = {}
        self._subs = []
        for name, key, cls in (
            ("joints", keys.sim_joints(cell, robot), msg.SimJoints),
            ("sim_cmd", keys.sim_joint_cmd(cell, robot), msg.SimCommand),
            ("modes", keys.robot_mode(cell, robot), msg.RobotMode),
            ("commands", keys.joint_velocity_cmd(cell, robot), msg.JointVelocityCommand),
            ("states", keys.robot_state(cell, robot), msg.RobotState),
            ("ground_truth", keys.sim_ground_truth(cell, SIM_ID), msg.GroundTruthReport),
        ):
            raw: list[tuple[int, bytes]] = []
            self.streams[name] = (cls, raw)
            self._subs.append(self.session.declare_subscriber(key, self._keep(raw)))

    @staticmethod
    def _keep(raw: list[tuple[int, bytes]]) -> Callable[[Any], None]:
        def on(sample) -> None:
            raw.append((time.monotonic_ns(), sample.payload.to_bytes()))

        return on

    def decoded(
        self, name: str, since_ns: int = 0, until_ns: int | None = None
    ) -> list[tuple[int, Any]]:
        """The samples of stream `name` that arrived in [since_ns, until_ns], decoded."""
        cls, raw = self.streams[name]
        out = []
        for t, payload in list(raw):
            if t < since_ns or (until_ns is not None and t > until_ns):
                continue
            try:
                out.append((t, msg.decode(payload, cls)))
            except msg.DecodeError:
                continue
        return out

    def latest(self, name: str) -> Any:
        cls, raw = self.streams[name]
        return msg.decode(raw[-1][1], cls) if raw else None

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
