"""The garbage collector's policy in a service, and the figures that measure it.

The real collector throughout: `settle_memory` acts on this test process's own heap, and the
Traffic window counts the passes it really makes.
"""

from __future__ import annotations

import gc
import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from cobotgear.bench.levers import winner
from services.runtime.lifecycle import GC_DEFAULT, GC_ENV, release_memory, settle_memory
from services.runtime.traffic import Traffic

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def unfrozen():
    yield
    gc.unfreeze()


def test_the_traffic_window_counts_the_collector_passes_in_it_and_none_after():
    t = Traffic()
    gc.collect()  # before the window: not counted
    t.open("test/memory")
    garbage = []
    for _ in range(3):
        gc.collect()
    for i in range(20_000):  # cycles, for the young generation to collect on its own
        a: list = [i]
        a.append(a)
        garbage.append(len(a))
    fig = t.figures()
    assert fig is not None
    assert fig["gc_passes"][2] >= 3
    assert fig["gc_passes"][0] >= 1
    assert fig["gc_s"] > 0.0 and fig["gc_max_ms"] > 0.0
    t.close()
    closed = t.figures()
    gc.collect()
    assert t.figures() == closed  # the window is shut: nothing after it counts
    assert t._on_gc not in gc.callbacks


def test_freeze_takes_the_start_up_heap_out_of_every_later_pass(monkeypatch, unfrozen):
    monkeypatch.setenv(GC_ENV, "freeze")
    gc.collect()
    before = len(gc.get_objects(generation=2))
    assert before > 10_000  # a test process's modules, functions and configs
    assert settle_memory(logging.getLogger("test")) == "freeze"
    assert gc.get_freeze_count() >= before
    assert len(gc.get_objects(generation=2)) < before / 100


def test_what_was_frozen_is_released_at_the_end(monkeypatch, unfrozen):
    monkeypatch.setenv(GC_ENV, "freeze")
    settle_memory(logging.getLogger("test"))
    assert gc.get_freeze_count() > 0
    release_memory()
    assert gc.get_freeze_count() == 0


def test_the_python_policy_leaves_the_collector_as_python_has_it(monkeypatch, unfrozen):
    monkeypatch.setenv(GC_ENV, "python")
    frozen = gc.get_freeze_count()
    assert settle_memory(logging.getLogger("test")) == "python"
    assert gc.get_freeze_count() == frozen


def test_without_a_policy_a_service_freezes_what_start_up_left(monkeypatch, unfrozen):
    monkeypatch.delenv(GC_ENV, raising=False)
    assert settle_memory(logging.getLogger("test")) == GC_DEFAULT == "freeze"
    assert gc.get_freeze_count() > 0


def test_an_unknown_policy_is_logged_and_the_default_used(monkeypatch, caplog, unfrozen):
    monkeypatch.setenv(GC_ENV, "sometimes")
    with caplog.at_level(logging.ERROR):
        assert settle_memory(logging.getLogger("test")) == GC_DEFAULT
    assert "COBOTGEAR_GC='sometimes' is not a collector policy (python, freeze)" in caplog.text
    assert gc.get_freeze_count() > 0  # the default: frozen


@pytest.mark.parametrize("policy", ["python", "freeze"])
def test_a_service_applies_the_policy_when_it_is_up_and_reports_its_collector(policy, tmp_path):
    """A real node (the sim's service, which builds MuJoCo and an arm model at start-up), run
    with the policy and a traffic directory: its traffic figures carry the collector's passes,
    and with `freeze` no full pass walks the start-up heap, so the longest one is short."""
    code = f"""
import os, sys, threading, time, gc
os.environ["{GC_ENV}"] = "{policy}"
os.environ["COBOTGEAR_TRAFFIC_DIR"] = sys.argv[1]
from services.node import Node
from services.runtime.session import ZenohConfig
from services.runtime.traffic import TRAFFIC
import numpy, mujoco, pinocchio  # a start-up heap of the kind services have
stop = threading.Event()
with Node("probe", "p0", "cellmem", ZenohConfig(), None, stop) as node:
    node.alive()
    print("frozen", gc.get_freeze_count(), flush=True)
    for _ in range(5):
        gc.collect()
    TRAFFIC.close()
TRAFFIC.write(sys.argv[1])
"""
    out = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    frozen = int(out.stdout.split("frozen")[1].split()[0])
    fig = json.loads((tmp_path / "probe-p0.json").read_text())
    assert fig["gc_passes"][2] >= 5
    if policy == "freeze":
        assert frozen > 10_000
    else:
        assert frozen == 0


def test_a_lever_is_kept_only_when_it_wins_in_every_pair_at_no_more_cpu_per_message():
    def run(target, cpu=100.0):
        return {"t": target, "control_path_us_per_msg": cpu}

    def med(target, cpu):
        return {"t": target, "control_path_us_per_msg": cpu}

    values = ("python", "freeze")
    base = [run(5.0, 95.0), run(9.0, 100.0), run(3.0, 105.0)]
    wins = {"python": base, "freeze": [run(1.0), run(2.0), run(2.9)]}
    once_not = {"python": base, "freeze": [run(1.0), run(2.0), run(3.1)]}
    baseline = med(5.0, 100.0)
    assert winner(wins, {"python": baseline, "freeze": med(2.0, 90.0)}, values, "t") == "freeze"
    # more CPU than the baseline's median, but within its own runs' spread: not a measured cost
    assert winner(wins, {"python": baseline, "freeze": med(2.0, 104.0)}, values, "t") == "freeze"
    # beyond the highest of the baseline's runs: a cost
    assert winner(wins, {"python": baseline, "freeze": med(2.0, 106.0)}, values, "t") == "python"
    # one pair lost: not measured to win
    assert winner(once_not, {"python": baseline, "freeze": med(2.0, 90.0)}, values, "t") == "python"
    unmeasured = {"python": [run(5.0)], "freeze": [run(None)]}
    assert winner(unmeasured, {"python": baseline, "freeze": med(None, 90.0)}, values, "t") == (
        "python"
    )
