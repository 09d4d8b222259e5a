"""Every table and plot in the docs, rendered from the results the commands wrote (results/).

`make figures` (`python -m cobotgear.figures`) rewrites in place each block of a Markdown file
between `<!-- figures:NAME -->` and `<!-- /figures -->` (BLOCKS) and each plot (PLOTS); `make
results` reruns the commands that measure first. Nothing here measures: every figure in the docs
is in a results file, with the commit, the machine, the date and the command that produced it.
`--check` writes nothing and lists what is stale.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Each results file, the command that writes it (`make results` runs them all) and the keys a
# file must have to be read at all.
RESULTS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "whole_arm": (
        "results/experiments/whole_arm.json",
        "make results-experiments",
        ("experiments",),
    ),
    "paper": ("results/experiments/paper.json", "make results-experiments", ("experiments",)),
    "forearm": ("results/forearm.json", "make results-experiments", ("experiments", "plots")),
    "grip_whole_arm": (
        "results/experiments/grip-whole_arm.json",
        "make results-experiments",
        ("experiments",),
    ),
    "grip_paper": (
        "results/experiments/grip-paper.json",
        "make results-experiments",
        ("experiments",),
    ),
    "faults": ("results/faults.json", "make results-faults", ("cases", "passed", "total", "date")),
    "core": (
        "results/bench-core.json",
        "make results-bench",
        ("control_step", "shaper", "lockstep"),
    ),
    "geometry": ("results/bench-geometry.json", "make results-bench", ("geometry",)),
    "stopping": ("results/bench-stopping.json", "make results-bench", ("stopping",)),
    "pipeline": ("results/bench-pipeline.json", "make results-bench", ("cases",)),
    "reach": ("results/bench-reach.json", "make results-bench", ("reach",)),
    "levers": ("results/bench-levers.json", "make results-levers", ("levers",)),
    "availability": (
        "results/bench-availability.json",
        "make results-availability",
        ("availability",),
    ),
    "availability_realtime": (
        "results/bench-availability-realtime.json",
        "make results-availability",
        ("availability",),
    ),
    "campaign_default": (
        "results/campaign-default/summary.json",
        "make results-campaign-default",
        ("campaign", "methods", "default_method"),
    ),
    # the last runs on the stiff simulated arm (5/10 rad/s², no lag), kept to show what the
    # realistic arm changed; nothing regenerates them
    "whole_arm_stiff": (
        "results/before-realistic-arm/experiments-whole_arm.json",
        "git show 7db60e5:results/experiments/whole_arm.json",
        ("experiments",),
    ),
    "paper_stiff": (
        "results/before-realistic-arm/experiments-paper.json",
        "git show 7db60e5:results/experiments/paper.json",
        ("experiments",),
    ),
    "sweep": ("results/campaign/sweep.json", "make results-sweep", ("judged", "runs", "claims")),
    "faults_stiff": (
        "results/before-realistic-arm/faults.json",
        "git show 7db60e5:results/faults.json",
        ("cases", "passed", "total", "date"),
    ),
    "campaign": (
        "results/campaign/summary.json",
        "make results-campaign",
        ("methods", "campaign", "default_method"),
    ),
    "campaign_heldout": (
        "results/campaign-heldout/summary.json",
        "make results-campaign-heldout",
        ("campaign", "methods", "default_method"),
    ),
    "campaign_still": (
        "results/campaign-still/summary.json",
        "make results-campaign-still",
        ("campaign", "methods", "default_method"),
    ),
}
PROVENANCE_KEYS = ("command", "date", "commit", "dirty", "machine", "duration_s")
MACHINE_KEYS = ("cpu", "cores", "ram_gib", "python", "load_average")

BLOCK_RE = re.compile(r"<!-- figures:(?P<name>[\w.-]+) -->\n(?P<body>.*?)<!-- /figures -->", re.S)
OPEN_RE = re.compile(r"<!-- figures:(?P<name>[\w.-]+) -->")


class FiguresError(Exception):
    """A results file that is missing or cannot be read, or a marker that names no block."""


def load(root: Path, key: str) -> dict:
    """The results file `key` of RESULTS under `root`, checked for what every reader needs."""
    rel, make, needs = RESULTS[key]
    path = root / rel
    if not path.is_file():
        raise FiguresError(f"{rel}: missing (`{make}` writes it)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FiguresError(f"{rel}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise FiguresError(f"{rel}: malformed: expected an object, got {type(data).__name__}")
    prov = data.get("provenance")
    if not isinstance(prov, dict):
        raise FiguresError(f"{rel}: malformed: no provenance (rerun `{make}`)")
    missing = [k for k in needs if k not in data]
    missing += [f"provenance.{k}" for k in PROVENANCE_KEYS if k not in prov]
    if isinstance(prov.get("machine"), dict):
        missing += [f"provenance.machine.{k}" for k in MACHINE_KEYS if k not in prov["machine"]]
    if missing:
        raise FiguresError(f"{rel}: malformed: no {', '.join(missing)}")
    return data


# --- pieces ------------------------------------------------------------------------------------


def _mm(x: float | None) -> str:
    return "–" if x is None else f"{1e3 * x:.1f}"


def _ms(x: float | None) -> str:
    return "never" if x is None else f"{1e3 * x:.0f}"


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def provenance_line(prov: dict, deterministic: bool = False) -> str:
    """Who measured a table: the command, the commit, the date, the machine and its load."""
    m = prov["machine"]
    if prov["commit"] is None:
        commit = "no git checkout"
    else:
        commit = f"commit `{prov['commit'][:10]}`" + (
            " with local changes" if prov["dirty"] else ""
        )
    command = f"`{prov['command']}`" if prov["command"] else "a Python call"
    where = (
        f"{m['cores']} cores ({m['cpu']}), {m['ram_gib']} GiB, Python {m['python']}, load "
        f"average {m['load_average'][0]:.1f} at the start"
    )
    if deterministic:
        where += "; lock-step, so any machine gives the same figures"
    return (
        f"*{command} at {commit}, {prov['date'][:10]}; {where}; it took "
        f"{_duration(prov['duration_s'])}.*"
    )


def _runs(report: dict) -> dict[str, dict]:
    return {m["name"]: m for runs in report["experiments"].values() for m in runs}


# --- the blocks --------------------------------------------------------------------------------


def experiments_table(report: dict) -> str:
    from cobotgear.experiments import markdown_table

    return (
        provenance_line(report["provenance"], deterministic=True) + "\n\n" + markdown_table(report)
    )


def _verdict(figures: str, holds: bool | None) -> str:
    if holds is None:
        return figures
    return f"{figures}: {'holds' if holds else '**does not hold**'}"


def experiments_claims(wa: dict, pa: dict) -> str:
    """The paper's claims and this implementation's rules, with each law's figures and, for the
    law a test asserts it of, whether it holds as tests/test_experiments.py judges it."""
    W, P = _runs(wa), _runs(pa)

    def goals(r: dict, tested: bool) -> str:
        ok = sum(
            m["collisions"] == 0 and m["completed"] and m["goals_reached"] == m["goals_total"]
            for m in r.values()
        )
        return _verdict(f"{ok} of {len(r)} runs", ok == len(r))

    def accel(r: dict, tested: bool) -> str:
        worst = max(m["max_accel_ratio"] for m in r.values())
        return _verdict(f"at most {worst:.3f} of the limit", worst <= 1.0 + 1e-9)

    def seps(r: dict, tested: bool) -> str:
        d = [r[f"theta/{t}"]["min_hand_robot_distance_m"] for t in (35, 40, 45, 50)]
        holds = d[-1] > d[0] and max(d) - min(d) < 0.005 if tested else None
        return _verdict(", ".join(_mm(x) for x in d) + " mm", holds)

    def going_round(r: dict, tested: bool) -> str:
        return (
            ", ".join(f"{r[f'theta/{t}']['task_duration_s']:.1f}" for t in (35, 40, 45, 50)) + " s"
        )

    def dat(r: dict, tested: bool) -> str:
        a, b = (r[f"dat/{d}"]["min_hand_robot_distance_m"] for d in ("0.1", "0.3"))
        return _verdict(f"{_mm(a)} vs {_mm(b)} mm", a < b)

    def path(r: dict, tested: bool) -> str:
        a, b = (r[f"dat/{d}"]["path_length_m"] for d in ("0.3", "0.2"))
        return _verdict(f"{a:.3f} vs {b:.3f} m", a > b + 1e-3 if tested else None)

    def task(r: dict, tested: bool) -> str:
        t = {k: r[k]["task_duration_s"] for k in r}
        tri, pp = ("triangle/no-hand", "triangle/hand"), ("pickplace/no-human", "pickplace/human")
        return _verdict(
            f"triangle {t[tri[0]]:.1f} → {t[tri[1]]:.1f} s, pick-and-place {t[pp[0]]:.1f} → "
            f"{t[pp[1]]:.1f} s",
            t[tri[1]] > t[tri[0]] and t[pp[1]] > t[pp[0]],
        )

    def chatter(r: dict, tested: bool) -> str:
        worst = max(r.values(), key=lambda m: m["type_switches"])
        holds = (
            all(m["type_switches"] <= 5 and m["zone_switches"] <= 10 for m in r.values())
            if tested
            else None
        )
        return _verdict(f"at most {worst['type_switches']} (`{worst['name']}`)", holds)

    def row(claim: str, asserts: str, f: Callable[[dict, bool], str], tested: str) -> str:
        cells = [f(W, tested in ("both", "whole_arm")), f(P, tested in ("both", "paper"))]
        return f"| {claim} | {asserts} | {cells[0]} | {cells[1]} |"

    rows = [
        "| claim or rule | the test asserts it of | whole-arm law | paper's law |",
        "| --- | --- | --- | --- |",
        row("no collision, every goal reached", "both laws", goals, "both"),
        row(
            "every command within the acceleration limit, step to step", "both laws", accel, "both"
        ),
        row(
            "a larger θOBS gives a larger separation (35°, 40°, 45°, 50°): 50° above 35°, all "
            "four within 5 mm",
            "the paper's law",
            seps,
            "paper",
        ),
        row("time to go round the hand (θOBS 35°, 40°, 45°, 50°)", "–", going_round, "none"),
        row("dAT 0.1 m gives a smaller separation than dAT 0.3 m", "both laws", dat, "both"),
        row(
            "dAT 0.3 m gives a longer path than dAT 0.2 m",
            "the paper's law, as a strict expected failure: not reproduced",
            path,
            "paper",
        ),
        row("the task takes longer with the human", "both laws", task, "both"),
        row(
            "no chatter: at most 5 type 1 ↔ 2 and 10 zone switches in a run",
            "the whole-arm law",
            chatter,
            "whole_arm",
        ),
    ]
    return "\n".join(rows)


def faults_table(report: dict) -> str:
    from cobotgear.faults import format_table

    return provenance_line(report["provenance"]) + "\n\n" + format_table(report)


# what each check is judged by, in the report's figures: (figure, unit)
CHECK_FIGURES = {
    "still": ("still_after_s", "ms"),
    "zero_cmd": ("zero_cmd_after_s", "ms"),
    "reported": ("reported_s", "ms"),
    "exits": ("exit_s", "ms"),
    "recovers": ("recovered_s", "ms"),
    "unaffected": ("stop_s", "ms"),
    "speed": ("max_tcp_speed_m_s", "m/s"),
    "clearance": ("real_hand_clearance_m", "mm"),
}


def _shown(x: float, unit: str) -> str:
    if unit == "m/s":
        return f"{x:.2f} m/s"
    return f"{x * 1e3:.0f} {unit}"  # ms, mm from s, m


def faults_summary(report: dict) -> str:
    """Per check, the least and the most of its figure over the cases that expect it."""
    from cobotgear.faults import CHECKS, FaultsConfig
    from cobotgear.faults.report import with_values

    cfg = FaultsConfig()
    rows = [
        "| what a case must show | cases | least | most |",
        "| --- | --- | --- | --- |",
    ]
    for check, (figure, unit) in CHECK_FIGURES.items():
        cases = [c for c in report["cases"] if check in c["checks"] and c["figures"] is not None]
        if not cases:
            continue
        values = []
        for c in cases:
            f = c["figures"]
            if check == "exits" and f.get("service_exit_s"):
                x = max((v for v in f["service_exit_s"].values() if v is not None), default=None)
            else:
                x = f[figure]
            values.append(x)
        known = [x for x in values if x is not None]
        never = len(values) - len(known)

        least = _shown(min(known), unit) if known else "never"
        most = _shown(max(known), unit) if known else "never"
        if never:
            most += f" (never in {never})"
        rows.append(f"| {with_values(CHECKS[check][1], cfg)} | {len(cases)} | {least} | {most} |")
    collisions = sum(c["figures"]["driven_collisions"] for c in report["cases"] if c["figures"])
    unmeasured = [c["name"] for c in report["cases"] if not c.get("measured", True)]
    failed = [c["name"] for c in report["cases"] if not c["passed"] and c["name"] not in unmeasured]
    rows += [
        "",
        f"Driven collisions in all {report['total']} cases: {collisions}. "
        + (f"Failed: {', '.join(f'`{n}`' for n in failed)}. " if failed else "")
        + (
            f"Not measured (the premise did not hold twice, counted as failures): "
            f"{', '.join(f'`{n}`' for n in unmeasured)}. "
            if unmeasured
            else ""
        )
        + ("Every case passed." if not failed and not unmeasured else ""),
    ]
    return "\n".join(rows)


def bench_core(fig: dict) -> str:
    steps = fig["control_step"]
    wa, pa = steps["whole_arm"], steps["paper"]
    rows = [
        provenance_line(fig["provenance"]),
        "",
        "| hands | whole-arm p50 µs | whole-arm p99 µs | paper p50 µs | paper p99 µs |",
        "| --- | --- | --- | --- | --- |",
    ]
    for k in wa:
        rows.append(
            f"| {k.split('_')[0]} | {wa[k]['p50_us']:.0f} | {wa[k]['p99_us']:.0f} | "
            f"{pa[k]['p50_us']:.0f} | {pa[k]['p99_us']:.0f} |"
        )
    sh, ls = fig["shaper"], fig["lockstep"]
    rows += [
        "",
        f"Command shaper, per step: ruckig {sh['ruckig']['p50_us']:.1f} µs p50 "
        f"({sh['ruckig']['p99_us']:.1f} µs p99), the per-joint filter of our own "
        f"{sh['own_filter']['p50_us']:.1f} µs ({sh['own_filter']['p99_us']:.1f} µs). Lock-step "
        f"simulator (`{ls['whole_arm']['scenario']}`, {ls['whole_arm']['control_hz']} Hz control, "
        "MuJoCo's ground truth every step): "
        + "; ".join(
            f"{law} {v['simulated_s']:.1f} s simulated in {v['wall_s']:.2f} s "
            f"({v['x_real_time']:.1f}× real time)"
            for law, v in ls.items()
        )
        + ".",
        "",
        "| aim | measured | met |",
        "| --- | --- | --- |",
        _aim("whole-arm step p99 ≤ 200 µs, one hand", wa["1_hands"]["p99_us"], 200, "µs"),
        _aim("whole-arm step p99 ≤ 500 µs, eight hands", wa["8_hands"]["p99_us"], 500, "µs"),
        _aim(
            "lock-step ≥ 20× real time (whole-arm)",
            ls["whole_arm"]["x_real_time"],
            20,
            "×",
            above=True,
        ),
    ]
    return "\n".join(rows)


def _aim(what: str, x: float | None, bound: float, unit: str, above: bool = False) -> str:
    if x is None:
        return f"| {what} | not measured | – |"
    met = x >= bound if above else x <= bound
    shown = {"×": f"{x:.1f}×", "ms": f"{x:.2f} ms"}.get(unit, f"{x:.0f} {unit}")
    return f"| {what} | {shown} | {'yes' if met else '**no**'} |"


def bench_geometry(fig: dict) -> str:
    g = fig["geometry"]
    acc, cost = g["accuracy_vs_mujoco"], g["cost"]
    names = {"exact_hulls": "exact hulls (GJK, coal)", "capsules": "enclosing capsules"}
    rows = [
        provenance_line(fig["provenance"]),
        "",
        "| distances | mean \\|error\\| (mm) | p95 (mm) | worst (mm) | mean error (mm) | cases | "
        "p50 µs, 1 hand | p50 µs, 8 hands |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for k, a in acc.items():
        rows.append(
            f"| {names.get(k, k)} | {a['mean_abs_mm']:.4g} | {a['p95_abs_mm']:.4g} | "
            f"{a['max_abs_mm']:.4g} | {a['mean_signed_mm']:.4g} | {a['n']} | "
            f"{cost['1_hands'][k]['p50_us']:.0f} | {cost['8_hands'][k]['p50_us']:.0f} |"
        )
    return "\n".join(rows)


def bench_stopping(fig: dict) -> str:
    from cobotgear.bench.stopping import format_table

    return provenance_line(fig["provenance"]) + "\n\n" + format_table(fig)


SERVICES = ("tracker", "sim", "robot_io", "supervisor", "controller")


def bench_pipeline(fig: dict) -> str:
    rows = [
        provenance_line(fig["provenance"]),
        "",
        "| hands × robots | processes | states, slowest robot | commands, slowest robot | "
        "latency p50 | p99 | p99.9 | floor p50 | floor p99 | ratio p50 / p99 | load average, "
        "start → end | protective stops |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in fig["cases"].values():
        lat, fl, ra = c["latency_ms"], c["floor_latency_ms"], c["latency_ratio"]
        stops = ", ".join(f"{k} {v}" for k, v in sorted(c["protective_stops"].items())) or "none"
        rows.append(
            f"| {c['hands']} × {c['robots']} | {c['processes']} | "
            f"{c['slowest_robot']['state_hz']:.0f} Hz | {c['slowest_robot']['command_hz']:.0f} Hz | "
            f"{_lat(lat, 'p50')} | {_lat(lat, 'p99')} | {_lat(lat, 'p99.9')} | "
            f"{_lat(fl, 'p50')} | {_lat(fl, 'p99')} | {ra.get('p50', '–')} / {ra.get('p99', '–')} | "
            f"{c['load_average'][0]:.1f} → {c['load_average'][1]:.1f} | {stops} |"
        )
    rows += [
        "",
        "CPU per message (µs), cell / floor (ratio):",
        "",
        "| case | " + " | ".join(SERVICES) + " |",
        "| --- |" + " --- |" * len(SERVICES),
    ]
    for name, c in fig["cases"].items():
        cells = []
        for kind in SERVICES:
            s, f = c["services"].get(kind), c["floor_services"].get(kind)
            if s is None or f is None:
                cells.append("–")
                continue
            ratio = c["cpu_per_msg_ratio"].get(kind)
            cells.append(
                f"{s['cpu_us_per_msg']:.0f} / {f['cpu_us_per_msg']:.0f}"
                + ("" if ratio is None else f" ({ratio:.2f})")
            )
        rows.append(f"| {name.replace('x', ' × ')} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def _lat(q: dict, k: str) -> str:
    return f"{q[k]:.2f} ms" if k in q else "–"


def bench_pipeline_aims(fig: dict) -> str:
    cases = fig["cases"]
    one, big = cases.get("1x1"), cases.get("8x4")
    ratios = [r for c in cases.values() for r in c["cpu_per_msg_ratio"].values()]
    rows = [
        "| aim | measured | met |",
        "| --- | --- | --- |",
        _aim("1 × 1: latency p99 ≤ 2 ms", one and one["latency_ms"].get("p99"), 2, "ms"),
        _aim(
            "8 × 4: every robot's states at ≥ 500 Hz",
            big and big["slowest_robot"]["state_hz"],
            500,
            "Hz",
            above=True,
        ),
        _aim(
            "8 × 4: every robot's commands at ≥ 500 Hz",
            big and big["slowest_robot"]["command_hz"],
            500,
            "Hz",
            above=True,
        ),
        _aim("8 × 4: latency p99 ≤ 5 ms", big and big["latency_ms"].get("p99"), 5, "ms"),
        _aim(
            "every service within 2× its floor's CPU per message (the worst)",
            max(ratios) if ratios else None,
            2,
            "×",
        ),
    ]
    return "\n".join(rows)


def arm_change(
    wa_before: dict, pa_before: dict, wa: dict, pa: dict, f_before: dict, f: dict
) -> str:
    """Each experiment's run on the stiff arm of before and on the realistic arm: contacts
    while driven and in free-drive, the minimum separation and the task time; and the fault
    cases whose verdict changed."""

    def pair(a: float | None, b: float | None, f: Callable[[float | None], str]) -> str:
        return f"{f(a)} → {f(b)}"

    def secs(x: float | None) -> str:
        return "–" if x is None else f"{x:.1f}"

    lines = [
        "| law | run | contacts driven | contacts in free-drive | min separation (mm) | "
        "task time (s) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for law, before, after in (("whole_arm", wa_before, wa), ("paper", pa_before, pa)):
        old, new = _runs(before), _runs(after)
        for name, r in new.items():
            o = old.get(name)
            if o is None or name.endswith(("no-hand", "no-human")):
                continue
            lines.append(
                f"| `{law}` | {name} | {o['collisions']} → {r['collisions']} | "
                f"{o['freedrive_contacts']} → {r['freedrive_contacts']} | "
                f"{pair(o['min_hand_robot_distance_m'], r['min_hand_robot_distance_m'], _mm)} | "
                f"{pair(o['task_duration_s'], r['task_duration_s'], secs)} |"
            )
    old_verdicts = {c["name"]: c["passed"] for c in f_before["cases"]}
    changed = [
        f"`{c['name']}` {'passes' if c['passed'] else 'fails'} now"
        for c in f["cases"]
        if c["name"] in old_verdicts and old_verdicts[c["name"]] != c["passed"]
    ]
    new_cases = [f"`{c['name']}`" for c in f["cases"] if c["name"] not in old_verdicts]
    lines += [
        "",
        f"The fault cases: {f_before['passed']} of {f_before['total']} passed on the stiff arm "
        f"({f_before['date']}), {f['passed']} of {f['total']} on the realistic arm "
        f"({f['date']}); "
        + (f"verdicts changed: {', '.join(changed)}" if changed else "no verdict changed")
        + (f"; new cases: {', '.join(new_cases)}." if new_cases else "."),
    ]
    return (
        "Before: "
        + provenance_line(wa_before["provenance"], deterministic=True)
        + "\n\nAfter: "
        + provenance_line(wa["provenance"], deterministic=True)
        + "\n\n"
        + "\n".join(lines)
    )


def campaign_families(summary: dict) -> str:
    """The default method's table by family, its worst scenarios and the campaign's wall time."""
    from cobotgear.campaign.run import HEADER, methods_table, summary_row

    c, name = summary["campaign"], summary["default_method"]
    m = summary["methods"][name]
    rows = [
        HEADER,
        *(summary_row(f, g) for f, g in m["families"].items()),
        summary_row("**all**", m["all"]),
    ]
    worst = ", ".join(
        f"{w['seed']}:{w['index']} {w['family']} ({1e3 * w['min_separation_m']:.1f} mm)"
        for w in m["worst"]["by_min_separation"]
    )
    runs = c["n_per_method"] * len(c["methods"])
    return (
        f"Every method, every metric (95 % intervals):\n\n{methods_table(summary)}\n\n"
        f"`{name}` by family:\n\n" + "\n".join(rows) + f"\n\nIts worst scenarios by minimum "
        f"separation (`--replay SEED:INDEX`): {worst}. The {runs} scenarios (each also run "
        f"once with no human, for the overhead) took {_duration(summary['wall_time_s'])} on "
        f"{c['workers']} workers, {summary['wall_time_s'] / runs:.2f} s a scenario. "
        + provenance_line(summary["provenance"], deterministic=True)
    )


def campaign_sweep(report: dict) -> str:
    """The sweep's claims, each with its figure, and the table of settings."""
    from cobotgear.campaign.sweep import markdown

    body = markdown(report).split("\n", 2)[2].replace("\n## ", "\n### ")
    body = body if not body.startswith("## ") else "#" + body
    return provenance_line(report["provenance"], deterministic=True) + "\n\n" + body.rstrip()


def grip_table(*reports: dict) -> str:
    """The grip under each law: contacts (and whose), the separation, the time in each mode."""
    rows = [
        "| law | contacts driven | contacts in free-drive (robot-caused) | min separation (mm) | "
        "free-drive (s) | protective stop (s) | task (s) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for report in reports:
        for m in report["experiments"]["grip"]:
            t = m["time_in_mode_s"]
            rows.append(
                f"| `{m['method']}` | {m['collisions']} | {m['freedrive_contacts']} "
                f"({m['robot_caused_contacts']}) | {_mm(m['min_hand_robot_distance_m'])} | "
                f"{t['freedrive']:.2f} | {t['protective_stop']:.2f} | "
                f"{m['task_duration_s']:.2f}{'' if m['completed'] else ' (not done)'} |"
            )
    prov = provenance_line(reports[0]["provenance"], deterministic=True)
    return prov + "\n\n" + "\n".join(rows)


def bench_reach(fig: dict) -> str:
    from cobotgear.bench.reach import format_table

    return provenance_line(fig["provenance"]) + "\n\n" + format_table(fig)


def bench_levers(fig: dict) -> str:
    """Each lever's values side by side: medians over their alternating runs of the 1×1 case."""
    rows = [
        "| lever | runs | e2e p50 (ms) | e2e p99 (ms) | p99 / its floor | states (Hz) | "
        "commands (Hz) | control path CPU | per message (µs) | longest collector pass (ms) | "
        "kept |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, lv in fig["levers"].items():
        for v in lv["values"]:
            m, runs = lv["median"][v], lv["runs"][v]
            rows.append(
                f"| `{name}={v}` | {len(runs)} | {m['e2e_p50_ms']} | {m['e2e_p99_ms']} | "
                f"{m['p99_ratio']} | {m['state_hz']} | {m['command_hz']} | "
                f"{m['control_path_pct']} % | {m['control_path_us_per_msg']} | "
                f"{m['control_path_gc_max_ms']} | {'**yes**' if lv['kept'] == v else 'no'} |"
            )
    rows.append("")
    rows.append(
        "Medians over each value's runs; the target of each lever: "
        + ", ".join(f"`{n}` {lv['target']}" for n, lv in fig["levers"].items())
        + "."
    )
    return provenance_line(fig["provenance"]) + "\n\n" + "\n".join(rows)


def bench_availability(*figs: dict) -> str:
    """The demo's runs beside busy processes, a row per way the cell was scheduled: late-data
    stops apart from the designed ones."""
    from cobotgear.bench.availability import LATE_DATA, scheduling

    rows = [
        "| scheduling | runs | busy processes | runs with a late-data stop | late-data stops | "
        "designed occlusions | other stops | time stopped per run (s) | collisions while driven "
        "| contacts in a stop | runs the launcher failed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    causes = []
    for fig in figs:
        a = fig["availability"]
        designed = a["stops"].get("tracker_occlusion", 0)
        other = sum(
            n for c, n in a["stops"].items() if c not in LATE_DATA and c != "tracker_occlusion"
        )
        rows.append(
            f"| {scheduling(a)} | {a['runs']} | {a['load']} | {a['runs_with_late_data_stops']} "
            f"| {a['late_data_stops']} | {designed} | {other} | {a['stopped_s_mean']} "
            f"| {a['collisions']} | {a.get('stopped_contacts', 'not counted')} "
            f"| {sum(1 for r in a['per_run'] if r['exit_code'] != 0)} |"
        )
        by_cause = ", ".join(f"{c} {n}" for c, n in a["stops"].items()) or "none"
        causes.append(
            f"Every stop by cause over the {a['runs']} runs, {scheduling(a)}: {by_cause}."
        )
    return (
        "\n\n".join(provenance_line(fig["provenance"]) for fig in figs)
        + "\n\n"
        + "\n".join(rows)
        + "\n\n"
        + "\n".join(causes)
    )


def campaign_table(summary: dict) -> str:
    """The campaign's methods side by side, in brief (docs/campaign.md has every metric)."""
    from cobotgear.campaign.run import pct, quantile

    c = summary["campaign"]
    rows = [
        "| method | robot-caused contacts | contacts | min separation p1 (mm) | completed | "
        "overhead (s) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for method, m in summary["methods"].items():
        a = m["all"]
        rows.append(
            f"| `{method}` | {a['robot_caused_contacts']} | {a['contacts']} | "
            f"{quantile(a['min_separation_m']['p1'])} | {pct(a['completed'])} | "
            f"{a['overhead_s']['mean']:.2f} |"
        )
    return (
        "\n".join(rows) + f"\n\n{c['n_per_method']} scenarios per method, seed {c['seed']}; "
        f"default `{summary['default_method']}`. "
        + provenance_line(summary["provenance"], deterministic=True)
    )


def _method_of(summary: dict) -> str:
    """The method a one-method campaign ran, else the default."""
    methods = summary["methods"]
    return next(iter(methods)) if len(methods) == 1 else summary["default_method"]


def campaign_default(summary: dict) -> str:
    """A one-method campaign (the default's own, or another's on the same seed): the table, the
    share of scenarios with a robot-caused contact (with its interval), each such scenario, and
    the wall time per scenario."""
    method = _method_of(summary)
    m = summary["methods"][method]
    a, n = m["all"], m["all"]["n"]
    share = a["any_robot_caused_contact"]
    lo, hi = share["ci95"]
    caused = m["worst"]["by_robot_caused_speed"]
    listed = (
        "; ".join(
            f"{w['seed']}:{w['index']} ({w['family']}, {w['max_robot_caused_speed_m_s']:.3g} m/s)"
            for w in caused
        )
        or "none"
    )
    closest = "; ".join(
        f"{w['seed']}:{w['index']} ({w['family']}, {_mm(w['min_separation_m'])} mm)"
        for w in m["worst"]["by_min_separation"]
    )
    wall = summary["wall_time_s"]
    return (
        campaign_table(summary) + f"\n\nScenarios with a robot-caused contact: {share['k']} of {n} "
        f"({100 * share['value']:.1f} %, 95 % interval {100 * lo:.1f}–{100 * hi:.1f} %); "
        "the fastest of them (`--replay S:I`): "
        f"{listed}. Closest approaches: {closest}. Wall time {wall / 60:.1f} min, "
        f"{wall / n:.2f} s a scenario (its run alone included) on {summary['campaign']['workers']} "
        "workers."
    )


def _caused(summary: dict) -> str:
    """A one-method campaign's scenarios with a robot-caused contact, with the share and its
    interval, and the fastest such contact."""
    a = summary["methods"][_method_of(summary)]["all"]
    share = a["any_robot_caused_contact"]
    lo, hi = share["ci95"]
    fastest = a["robot_caused_speed_m_s"]["max"]
    speed = "" if fastest is None else f", the fastest toward the hand at {fastest:.3f} m/s"
    return (
        f"{share['k']} with a robot-caused contact ({100 * share['value']:.1f} %, 95 % interval "
        f"{100 * lo:.1f}–{100 * hi:.1f} %{speed})"
    )


def campaign_default_brief(summary: dict, other: dict, heldout: dict | None = None) -> str:
    """One sentence for the README: the default method's own campaign, `other` (another
    method's) when it ran the same scenarios, and the default on a held-out seed."""
    method = _method_of(summary)
    a = summary["methods"][method]["all"]
    same = (other["campaign"]["seed"], other["campaign"]["n_per_method"]) == (
        summary["campaign"]["seed"],
        summary["campaign"]["n_per_method"],
    )
    also = f"; `{_method_of(other)}` on the same scenarios: {_caused(other)}" if same else ""
    if heldout is not None and _method_of(heldout) == method:
        c = heldout["campaign"]
        also += f"; on seed {c['seed']}'s {c['n_per_method']}, held out: {_caused(heldout)}"
    return (
        f"`{method}` alone over {a['n']} scenarios of seed {summary['campaign']['seed']}: "
        f"{_caused(summary)}{also}; "
        f"[docs/campaign.md](docs/campaign.md#the-default-method-alone-1000-scenarios) says what they are."
    )


def forearm_table(report: dict) -> str:
    from cobotgear.experiments import markdown_table

    closest = "; ".join(
        f"{r['method']} {_mm(r['closest']['clearance_m'])} mm from `{r['closest']['link']}` at "
        f"{r['closest']['t_s']:.2f} s"
        for r in report["plots"]["forearm"]["runs"]
    )
    return (
        provenance_line(report["provenance"], deterministic=True)
        + "\n\n"
        + markdown_table(report)
        + f"\n\nClosest approach (ground truth): {closest}."
    )


# name -> (the results it reads, how it renders them)
BLOCKS: dict[str, tuple[tuple[str, ...], Callable[..., str]]] = {
    "experiments-whole_arm": (("whole_arm",), experiments_table),
    "experiments-paper": (("paper",), experiments_table),
    "experiments-claims": (("whole_arm", "paper"), experiments_claims),
    "forearm": (("forearm",), forearm_table),
    "faults": (("faults",), faults_table),
    "faults-summary": (("faults",), faults_summary),
    "bench-core": (("core",), bench_core),
    "bench-geometry": (("geometry",), bench_geometry),
    "bench-stopping": (("stopping",), bench_stopping),
    "bench-pipeline": (("pipeline",), bench_pipeline),
    "bench-pipeline-aims": (("pipeline",), bench_pipeline_aims),
    "campaign": (("campaign",), campaign_table),
    "grip": (("grip_whole_arm", "grip_paper"), grip_table),
    "bench-reach": (("reach",), bench_reach),
    "bench-levers": (("levers",), bench_levers),
    "bench-availability": (("availability", "availability_realtime"), bench_availability),
    "campaign-default": (("campaign_default",), campaign_default),
    "campaign-default-brief": (
        ("campaign_default", "campaign_still", "campaign_heldout"),
        campaign_default_brief,
    ),
    "campaign-still": (("campaign_still",), campaign_default),
    "campaign-heldout": (("campaign_heldout",), campaign_default),
    "campaign-families": (("campaign",), campaign_families),
    "campaign-sweep": (("sweep",), campaign_sweep),
    "arm-change": (
        ("whole_arm_stiff", "paper_stiff", "whole_arm", "paper", "faults_stiff", "faults"),
        arm_change,
    ),
}


def _draw_forearm(report: dict, path: Path) -> None:
    from cobotgear.experiments.plots import forearm

    forearm(report["plots"]["forearm"], path)


def _draw_pipeline(fig: dict, path: Path) -> None:
    from cobotgear.bench.pipeline import plot_latency

    plot_latency(fig["cases"], path)


# the plot -> (the results it reads, how it draws them)
def _draw_sweep(claim: str) -> Callable[[dict, Path], None]:
    def draw(report: dict, path: Path) -> None:
        from cobotgear.campaign.sweep import figure

        figure(claim, report, path)

    return draw


PLOTS: dict[str, tuple[str, Callable[[dict, Path], None]]] = {
    "docs/forearm.png": ("forearm", _draw_forearm),
    **{
        f"docs/sweep-{claim}.png": ("sweep", _draw_sweep(claim))
        for claim in ("theta", "dat_small", "dat_path", "tasks")
    },
    "docs/pipeline-latency.png": ("pipeline", _draw_pipeline),
}


# --- rendering ---------------------------------------------------------------------------------


class _Results:
    """The results files under a root, each loaded (and checked) once."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._loaded: dict[str, dict] = {}

    def __getitem__(self, key: str) -> dict:
        if key not in self._loaded:
            self._loaded[key] = load(self.root, key)
        return self._loaded[key]


def _malformed(keys: tuple[str, ...], what: str, exc: Exception) -> FiguresError:
    files = ", ".join(RESULTS[k][0] for k in keys)
    detail = f"no {exc}" if isinstance(exc, KeyError) else f"{type(exc).__name__}: {exc}"
    return FiguresError(f"{files}: malformed for {what}: {detail}")


def render_block(name: str, results: _Results) -> str:
    """The text of block `name` from the results it reads."""
    if name not in BLOCKS:
        raise FiguresError(f"no block `figures:{name}` (known: {', '.join(BLOCKS)})")
    keys, render = BLOCKS[name]
    data = [results[k] for k in keys]
    try:
        return render(*data)
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise _malformed(keys, f"figures:{name}", exc) from exc


def render_markdown(text: str, results: _Results, where: str = "") -> str:
    """`text` with every figures block rendered anew."""
    opened = OPEN_RE.findall(text)
    closed = [m.group("name") for m in BLOCK_RE.finditer(text)]
    if opened != closed:
        lost = [n for n in opened if n not in closed] or opened
        raise FiguresError(f"{where}: `figures:{lost[0]}` is not closed by <!-- /figures -->")

    def block(m: re.Match) -> str:
        return (
            f"<!-- figures:{m['name']} -->\n{render_block(m['name'], results)}\n<!-- /figures -->"
        )

    return BLOCK_RE.sub(block, text)


def markdown_files(root: Path) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def render(root: Path = ROOT) -> dict[Path, bytes]:
    """Every file `make figures` writes, as it would write it: each Markdown file with blocks
    and each plot."""
    results = _Results(root)
    out: dict[Path, bytes] = {}
    for path in markdown_files(root):
        if not path.is_file():
            continue
        text = path.read_text()
        if OPEN_RE.search(text):
            out[path] = render_markdown(text, results, str(path.relative_to(root))).encode()
    with tempfile.TemporaryDirectory() as tmp:
        for rel, (key, draw) in PLOTS.items():
            png = Path(tmp) / Path(rel).name
            data = results[key]
            try:
                draw(data, png)
            except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
                raise _malformed((key,), rel, exc) from exc
            out[root / rel] = png.read_bytes()
    return out


def _same(path: Path, new: bytes) -> bool:
    """Whether `path` holds `new`: a PNG by its pixels (the encoder's bytes may differ)."""
    if not path.is_file():
        return False
    old = path.read_bytes()
    if old == new or path.suffix != ".png":
        return old == new
    import io

    import matplotlib.image as mpimg
    import numpy as np

    a, b = mpimg.imread(io.BytesIO(old)), mpimg.imread(io.BytesIO(new))
    return a.shape == b.shape and bool(np.array_equal(a, b))


def stale(root: Path = ROOT) -> list[Path]:
    """The files whose content is not what `make figures` would write."""
    return [p for p, new in render(root).items() if not _same(p, new)]


def write(root: Path = ROOT) -> list[Path]:
    """Render every block and plot in place; the files that changed."""
    changed = []
    for path, new in render(root).items():
        if not _same(path, new):
            path.write_bytes(new)
            changed.append(path)
    return changed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cobotgear.figures", description=__doc__)
    p.add_argument("--check", action="store_true", help="write nothing; list the stale files")
    p.add_argument("--root", type=Path, default=ROOT, help="the checkout (default: this one)")
    args = p.parse_args(argv)
    try:
        files = stale(args.root) if args.check else write(args.root)
    except FiguresError as exc:
        print(f"figures: error: {exc}", file=sys.stderr)
        return 2
    for path in files:
        print(f"{'stale' if args.check else 'wrote'}: {path.relative_to(args.root)}")
    return 1 if args.check and files else 0


if __name__ == "__main__":
    sys.exit(main())
