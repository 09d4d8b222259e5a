"""The `ur` backend in a process of its own, fed as robot_io feeds it, for the link-loss tests.

`python -m tests.support.ur_backend_process HOST` connects a URBackend (the real ur_rtde) to
the controller at HOST, calls send_action with `DQ` every 10 ms, and prints one line whenever
what it observes changes: `obs hold=WORD moving=BOOL reconnects=N` (hold `none` when it does
not hold). On stdin it takes `resume` (answered `resume ok` or `resume refused: why`) and
`quit`. A process of its own because ur_rtde 1.6.5 may crash the process that hosts it when
its control interface's link drops (its receive thread and the caller's both reconnect): the
test then sees the process end, and judges the arm by the controller's own samples.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np

from tests.support.urcontroller import ROOT

DQ = (0.2, 0.0, 0.0, 0.0, 0.0, 0.0)


def main(host: str) -> None:
    from services.robot_io.ur import URBackend, URConfig

    backend = URBackend("robot0", URConfig(host, link_timeout_s=1.0, rtde_watchdog_hz=5.0))
    backend.connect()
    commands: list[str] = []
    threading.Thread(target=lambda: commands.extend(sys.stdin), daemon=True).start()
    dq, last = np.array(DQ), ""
    while True:
        backend.send_action(dq, False)
        o = backend.get_observation()
        if o is not None:
            moving = bool(np.allclose(o.dq_rad_s, dq, atol=1e-9))
            line = f"obs hold={o.hold or 'none'} moving={moving} "
            line += f"reconnects={backend.stats.reconnects}"
            if line != last:
                print(line, flush=True)
                last = line
        while commands:
            cmd = commands.pop(0).strip()
            if cmd == "quit":
                backend.disconnect()
                return
            if cmd == "resume":
                why = backend.resume()
                print("resume ok" if why is None else f"resume refused: {why}", flush=True)
        time.sleep(0.01)


class BackendProcess:
    """The process above, its lines kept: `.hold`, `.moving`, `.send(cmd)`, `.alive`."""

    def __init__(self, host: str) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.support.ur_backend_process", host],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.strip())
                self._cond.notify_all()

    @property
    def last(self) -> dict[str, str]:
        """The last `obs` line's fields."""
        return self._last()

    def _last(self) -> dict[str, str]:
        with self._cond:
            obs = [x for x in self.lines if x.startswith("obs ")]
        return dict(kv.split("=", 1) for kv in obs[-1].split()[1:]) if obs else {}

    @property
    def hold(self) -> str | None:
        return self._last().get("hold")

    @property
    def moving(self) -> bool:
        """Following `DQ`, not held: a held arm can move for a few periods on the command
        ur_rtde passes to the script its reconnect uploads, before the backend's brake lands."""
        last = self._last()
        return last.get("hold") == "none" and last.get("moving") == "True"

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, cmd: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def __enter__(self) -> BackendProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.alive:
            try:
                self.send("quit")
                self.proc.wait(15)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
        self.proc.wait(5)


if __name__ == "__main__":
    main(sys.argv[1])
