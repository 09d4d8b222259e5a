"""Performance figures (printed, never asserted): `cobotgear bench core [--json]`."""

from __future__ import annotations

import gc
import os
import platform
import time

import numpy as np

from common.config import ControlConfig
from common.control.apf import Obstacle
from common.control.core import ControlCore, Goal
from common.robot_model import UR10Model, inverse_kinematics


def machine() -> dict:
    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "python": platform.python_version(), "platform": platform.platform()}


def _percentiles(samples_ns: list[int]) -> dict:
    a = np.array(samples_ns) / 1e3
    return {"p50_us": round(float(np.percentile(a, 50)), 1),
            "p99_us": round(float(np.percentile(a, 99)), 1),
            "max_us": round(float(a.max()), 1), "n": len(a)}


def control_step(n_hands: int, n_steps: int = 20000, seed: int = 1) -> dict:
    """One full control step (tree + APF + Jacobian + DLS + limits) with hands inside dAT.

    The hands are scattered 0.13–0.19 m around the TCP, so each step evaluates every repulsion
    (the worst case); the state moves a little each step so nothing is cached.
    """
    rng = np.random.default_rng(seed)
    cfg = ControlConfig()
    model = UR10Model()
    core = ControlCore(cfg, model)
    q0 = inverse_kinematics(model, np.array([0.0, 0.8, 0.7]))
    p_tcp = model.kinematics(q0, np.zeros(6)).p_cell_tcp
    goal = Goal((0.3, 0.8, 0.7))
    qs = q0 + rng.normal(scale=0.002, size=(n_steps, 6))
    dqs = rng.normal(scale=0.05, size=(n_steps, 6))
    hand_sets = []
    for _ in range(64):
        dirs = rng.normal(size=(n_hands, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        pts = p_tcp + dirs * rng.uniform(0.13, 0.19, size=(n_hands, 1))
        hand_sets.append([Obstacle(f"hand{i}", tuple(p)) for i, p in enumerate(pts)])
    samples: list[int] = []
    gc.disable()
    try:
        for k in range(n_steps):
            hands = hand_sets[k % 64]
            t0 = time.perf_counter_ns()
            core.step(qs[k], dqs[k], goal, hands)
            samples.append(time.perf_counter_ns() - t0)
    finally:
        gc.enable()
    return _percentiles(samples[n_steps // 10:])


def lockstep_speed() -> dict:
    """The triangle scenario with its hand, run lock-step at 500 Hz: simulated s per wall s."""
    from cobotgear.experiments.runner import run
    from cobotgear.experiments.scenarios import triangle_scenarios

    scn = triangle_scenarios()[1]
    t0 = time.perf_counter()
    result = run(scn)
    wall = time.perf_counter() - t0
    sim_s = result.metrics["task_duration_s"]
    return {"scenario": scn.name, "control_hz": round(1.0 / scn.control.dt_s),
            "simulated_s": round(sim_s, 2), "wall_s": round(wall, 2),
            "x_real_time": round(sim_s / wall, 1)}


def run(what: str) -> dict:
    if what != "core":
        raise ValueError(f"unknown benchmark {what!r}")
    return {"machine": machine(),
            "control_step": {f"{n}_hands": control_step(n) for n in (0, 1, 2, 4, 8)},
            "lockstep": lockstep_speed()}


def format_table(fig: dict) -> str:
    m = fig["machine"]
    lines = [f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}",
             "", "control step (tree + APF + Jacobian + DLS + limits), one robot:",
             f"  {'hands':>5}  {'p50 µs':>8}  {'p99 µs':>8}  {'max µs':>8}"]
    for k, v in fig["control_step"].items():
        lines.append(f"  {k.split('_')[0]:>5}  {v['p50_us']:>8}  {v['p99_us']:>8}  {v['max_us']:>8}")
    ls = fig["lockstep"]
    lines += ["", f"lock-step simulator ({ls['scenario']}, {ls['control_hz']} Hz control): "
                  f"{ls['simulated_s']} s simulated in {ls['wall_s']} s wall = "
                  f"{ls['x_real_time']}x real time"]
    return "\n".join(lines)
