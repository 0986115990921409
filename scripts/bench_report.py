#!/usr/bin/env python3
"""Collects bench/raw/*.json (written by the bench_*.py scripts) into bench/results.json and
bench/results.md: machine, every figure against its target (met / MISSED), allocator agreement,
per-node resources and the profiles' top entries.

Usage: scripts/bench_report.py [--raw DIR] [--out DIR] [--wall SECONDS]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import ROOT, fmt_seconds, machine

ORDER = [
    "hop_s",
    "control_tick_s",
    "allocator_solve_s",
    "plant_step_s",
    "rtf_inprocess",
    "rtf_lockstep",
    "loop_latency_s",
    "timer_jitter_s",
    "rss_bytes",
    "cpu_fraction",
    "campaign_samples_per_second_per_worker",
    "campaign_speedup_1_to_2_workers",
    "campaign_sample_cpu_s",
]
RUN_FIGURES = {"rtf_inprocess", "rtf_lockstep", "rss_bytes", "cpu_fraction"}  # whole runs: min / median / max


CPU_GOAL = 0.05  # fraction of one core per node in realtime
CAMPAIGN_SPEEDUP_GOAL = 1.7  # issue 14: 1 -> 2 workers
CONTACT_SAMPLES, CONTACT_BUDGET_S = 1000, 900.0  # campaigns/contact.yaml on 2 workers: <= 15 min
STACK_NODES = ("plant", "collision_detector", "tension_manager", "controller", "allocator", "recorder")
COMPOSED = ("control", "control_plant", "all")  # bench_stack.py --compose variants (rows prefixed "--compose X: ")


# allocator goal rows: (label, proxsuite variant, yardstick variant, exact variant name?, definition)
ALLOCATOR_RATIOS = (
    (
        "allocator median, interleaved",
        "proxsuite_distribute_tensions",
        "quadprog_distribute_tensions",
        True,
        "the allocator's whole call as it runs (proxsuite) / the same call with quadprog, interleaved",
    ),
    (
        "allocator median, back-to-back",
        "proxsuite_distribute_tensions (back-to-back)",
        "quadprog_distribute_tensions (back-to-back)",
        False,
        "the same, each solver over all problems in a row",
    ),
    (
        "allocator QP median, interleaved",
        "proxsuite_solve_box_qp",
        "quadprog",
        True,
        "the allocator's QP alone: proxsuite (cdpr_model.qp.solve_box_qp) / quadprog, same problems, interleaved",
    ),
    (
        "allocator QP median, back-to-back",
        "proxsuite_solve_box_qp (back-to-back)",
        "quadprog (back-to-back)",
        False,
        "the same, each solver over all problems in a row",
    ),
)


def _find(rows, name: str, variant_start: str, exact: bool = False) -> dict | None:
    return next(
        (
            r
            for r in rows
            if r["figure"] == name
            and (r["variant"] == variant_start if exact else r["variant"].startswith(variant_start))
        ),
        None,
    )


def _stat(row: dict | None, key: str) -> float | None:
    return None if row is None else row["stats"].get(key)


def _ratio(name: str, measured: float | None, reference: float | None, goal: str, formula: str, unit: str) -> dict:
    """measured / reference with the goal "<= 1" or ">= 1" (None when a figure is missing)."""
    ratio = None if measured is None or not reference else measured / reference
    met = None if ratio is None else (ratio <= 1.0 if goal == "<= 1" else ratio >= 1.0)
    return {
        "name": name,
        "measured": measured,
        "reference": reference,
        "ratio": ratio,
        "goal": goal,
        "met": met,
        "formula": formula,
        "unit": unit,
    }


def ratios(rows) -> list[dict]:
    """Every speed figure against what it is compared with in the same bench run, and the absolute
    targets, as rows {name, measured, reference, ratio, goal, met, formula, unit}."""
    hop_p99 = _stat(_find(rows, "hop_s", "one hop (round trip"), "p99")
    tick_p99 = _stat(_find(rows, "control_tick_s", "res_iss_clf_qp"), "p99")
    out = []
    budget = None if hop_p99 is None or tick_p99 is None else 1.5 * (3 * hop_p99 + tick_p99)
    composed_latency = [
        (f"--compose {c}: {variant}", f"{label}, --compose {c}")
        for c in COMPOSED
        for variant, label in (
            ("state published -> tension_cmd received (steady", "loop latency p99 (recorder)"),
            ("at the plant", "loop latency p99 (at the plant)"),
        )
    ]
    for variant, label in (
        ("state published -> tension_cmd received (steady", "loop latency p99 (recorder)"),
        ("at the plant", "loop latency p99 (at the plant)"),
        *composed_latency,
    ):
        out.append(
            _ratio(
                label,
                _stat(_find(rows, "loop_latency_s", variant), "p99"),
                budget,
                "<= 1",
                "realtime loop latency p99 / (1.5 x (3 x bare hop p99 + res_iss_clf_qp tick p99))",
                "s",
            )
        )
    rtf_in = _stat(_find(rows, "rtf_inprocess", ""), "median")
    out.append(
        _ratio(
            "lockstep RTF (median)",
            _stat(_find(rows, "rtf_lockstep", "stepping"), "median"),
            None if rtf_in is None else 0.5 * rtf_in,
            ">= 1",
            "lockstep RTF / (0.5 x in-process RTF)",
            "x",
        )
    )
    for c in COMPOSED:
        out.append(
            _ratio(
                f"lockstep RTF (median), --compose {c}",
                _stat(_find(rows, "rtf_lockstep", f"--compose {c}: stepping"), "median"),
                None if rtf_in is None else 0.5 * rtf_in,
                ">= 1",
                f"lockstep RTF with `cdpr run --compose {c}` / (0.5 x in-process RTF)",
                "x",
            )
        )
    for label, ours, theirs, exact, how in ALLOCATOR_RATIOS:
        out.append(
            _ratio(
                label,
                _stat(_find(rows, "allocator_solve_s", ours, exact), "median"),
                _stat(_find(rows, "allocator_solve_s", theirs, exact), "median"),
                "<= 1",
                how,
                "s",
            )
        )
    for node in STACK_NODES:
        row = next((r for r in rows if r["figure"] == "cpu_fraction" and r["variant"] == node), None)
        out.append(
            _ratio(
                f"CPU {node} (realtime, max over runs)",
                _stat(row, "max"),
                CPU_GOAL,
                "<= 1",
                "CPU s / wall s over the plant's active period / 0.05 core",
                "fraction of one core",
            )
        )
    for c in COMPOSED:
        out.append(
            _ratio(
                f"CPU per node in the container, --compose {c} (realtime, max over runs)",
                _stat(_find(rows, "cpu_fraction", f"--compose {c}: per node in the container"), "max"),
                CPU_GOAL,
                "<= 1",
                "container CPU s / wall s over the plant's active period / its node count / 0.05 core",
                "fraction of one core",
            )
        )
    floor = _find(rows, "cpu_fraction", "bare rclpy echo process (")
    out.append(
        _ratio(
            "CPU floor: bare rclpy echo of a 100 Hz PlatformState",
            _stat(floor, "max"),
            CPU_GOAL,
            "<= 1",
            "what receiving and re-sending one message per plant period costs, / 0.05 core",
            "fraction of one core",
        )
    )
    out.append(_ratio("control tick p99 (absolute)", tick_p99, 0.5e-3, "<= 1", "res_iss_clf_qp tick p99 / 0.5 ms", "s"))
    step = [r for r in rows if r["figure"] == "plant_step_s"]
    out.append(
        _ratio(
            "plant step median, slowest snapshot (absolute)",
            max((_stat(r, "median") for r in step), default=None),
            100e-6,
            "<= 1",
            "largest plant_step_s median / 100 µs",
            "s",
        )
    )
    out.append(_ratio("in-process RTF median (absolute)", rtf_in, 20.0, ">= 1", "in-process RTF / 20", "x"))
    return out + campaign_ratios(rows)


def campaign_ratios(rows) -> list[dict]:
    """scripts/bench_campaign.py: the 1 -> 2 worker speed-up against its goal, and contact.yaml's wall
    time projected from the 2-worker throughput against the 15-minute budget."""
    speedup = _stat(_find(rows, "campaign_speedup_1_to_2_workers", ""), "median")
    per_worker_2 = _stat(_find(rows, "campaign_samples_per_second_per_worker", "2 workers"), "max")
    projected = None if not per_worker_2 else CONTACT_SAMPLES / (2 * per_worker_2)
    return [
        _ratio(
            "campaign speed-up 1 -> 2 workers",
            speedup,
            CAMPAIGN_SPEEDUP_GOAL,
            ">= 1",
            f"(time of the samples on 1 worker / on 2 workers) / {CAMPAIGN_SPEEDUP_GOAL}",
            "x",
        ),
        _ratio(
            "campaigns/contact.yaml projected wall time, 2 workers",
            projected,
            CONTACT_BUDGET_S,
            "<= 1",
            f"{CONTACT_SAMPLES} / (2 x best samples/s/worker with 2 workers) / {CONTACT_BUDGET_S:g} s "
            "(cluster start-up not counted)",
            "s",
        ),
    ]


def ratios_table(items) -> list[str]:
    out = ["| figure | measured | compared with | ratio | goal | status | how |", "|---|---|---|---|---|---|---|"]
    for r in items:
        unit = r["unit"] if r["unit"] in ("s", "x") else ""
        st = "—" if r["met"] is None else ("met" if r["met"] else "**MISSED**")
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}"
        out.append(
            f"| {r['name']} | {value(r['measured'], unit)} | {value(r['reference'], unit)} | {ratio} | "
            f"{r['goal']} | {st} | {r['formula']} |"
        )
    return out


def value(v, unit: str) -> str:
    if v is None:
        return "-"
    if unit == "s":
        return fmt_seconds(v)
    if unit == "bytes":
        return f"{v / 1e6:.1f} MB"
    if unit == "x":
        return f"{v:.2f}"
    return f"{v:.3f}"


def status(row) -> str:
    text = "—" if row.get("met") is None else ("met" if row["met"] else "**MISSED**")
    cpu = row.get("met_cpu_time")
    if cpu is not None:
        text += f" (CPU time: {'met' if cpu else 'missed'})"
    return text


def figures_table(rows) -> list[str]:
    out = [
        "| figure | variant | n | min | median | p99 | max | p99 "
        "CPU-time | target | status | load 1-min before→after |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s, u = r["stats"], r["unit"]
        cpu = (r.get("extra") or {}).get("cpu_time")
        loads = r.get("load_average_before_after") or []
        load = "→".join(f"{la[0]:.2f}" for la in loads if la)
        p99 = "" if r["figure"] in RUN_FIGURES else value(s.get("p99"), u)
        out.append(
            f"| {r['figure']} | {r['variant']} | {s['n']} | {value(s.get('min'), u)} | {value(s.get('median'), u)} | "
            f"{p99} | {value(s.get('max'), u)} | {value(cpu.get('p99'), u) if cpu else ''} | {r.get('target') or ''} | "
            f"{status(r)} | {load} |"
        )
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--raw", default=str(ROOT / "bench" / "raw"))
    parser.add_argument("--out", default=str(ROOT / "bench"))
    parser.add_argument("--wall", type=float, default=None, help="total wall time of bench.sh [s]")
    parser.add_argument("--load-start", default=None, help="1/5/15-minute load average when bench.sh started")
    args = parser.parse_args(argv)
    raw_dir, out = Path(args.raw), Path(args.out)
    raw = {p.stem: json.loads(p.read_text()) for p in sorted(raw_dir.glob("*.json"))}
    rows = [r for part in raw.values() for r in part.get("figures", [])]
    rows.sort(key=lambda r: ORDER.index(r["figure"]) if r["figure"] in ORDER else len(ORDER))
    mach = machine()
    mach["load_average_start"] = [float(v) for v in args.load_start.split()] if args.load_start else None
    speed = ratios(rows)
    results = {
        "machine": mach,
        "bench_wall_s": args.wall,
        "ratios": speed,
        "figures": rows,
        "allocator": {
            k: raw.get("allocators", {}).get(k)
            for k in ("agreement", "quality", "problems", "reduced_cable2_problems", "infeasible_problems")
        },
        "stack_runs": raw.get("stack", {}).get("runs"),
        "profiles": raw.get("profile"),
    }
    out.mkdir(parents=True, exist_ok=True)

    md = [
        "# Benchmark results",
        "",
        f"Generated by `scripts/bench.sh` on {mach['date_utc']}"
        + (f" in {args.wall:.0f} s" if args.wall else "")
        + ". Raw data: `bench/results.json`; "
        "figure definitions and how to reproduce each: `bench/README.md`.",
        "",
        "## Machine",
        "",
        f"- CPU: {mach['cpu_model']} ({mach['cores']} cores; load average at the start "
        f"{mach.get('load_average_start')}), memory {mach['memory_bytes'] / 2**30:.1f} GiB, "
        f"kernel {mach['kernel']}, Python {mach['python']}",
        "- versions: " + ", ".join(f"{k} {v}" for k, v in mach["versions"].items() if v),
        "- environment: " + ", ".join(f"{k}={v}" for k, v in mach["env"].items() if v),
        f"- load average at the end (1/5/15 min): {mach['load_average']}. The machine is shared with other engineers' "
        "test runs, so figures are noisy: each row records the 1-minute load before and after it, and the "
        "in-process timings also give the CPU time of the timed thread (time.thread_time): a wall-clock "
        "p99 well above the CPU-time p99 is preemption by other processes, not our code.",
        "",
        "## Speed as ratios (every figure against its yardstick measured in the same run)",
        "",
        "Absolute times do not carry between machines or loads; ratios measured in one run do. The yardsticks: "
        "a bare rclpy hop of a PlatformState between two processes (scripts/bench_hop.py, the nodes' executor and "
        "QoS), the control tick, the in-process RTF and quadprog on the allocator's own problems.",
        "",
    ]
    md += ratios_table(speed)
    md += ["", "## Figures vs targets", ""]
    md += figures_table(rows)
    noted = [r for r in rows if r.get("notes")]
    if noted:
        md += ["", "### Notes per figure", ""]
        md += [f"- {r['figure']} / {r['variant']}: {r['notes']}" for r in noted]
    alloc = results["allocator"]
    if alloc.get("quality"):
        md += [
            "",
            "## Allocator solvers: agreement and quality",
            "",
            f"{alloc['problems']} problems of the reference run "
            f"({alloc['reduced_cable2_problems']} with cable 2's upper "
            f"bound reduced; {alloc['infeasible_problems']} infeasible for proxsuite). Pott's method minimises "
            "‖τ − τ_m‖ (τ_m mid-range), not ‖τ‖: it is compared with the exact bounded optimum of its own objective.",
            "",
            "| solver | returned | feasible (|Wτ−w|, bounds ≤ 1e-6) | max ‖Wτ−w‖∞ | max bound violation [N] | "
            "max ‖τ‖² excess vs proxsuite [N²] | vs own-objective optimum: max |Δτ| [N] |",
            "|---|---|---|---|---|---|---|",
        ]
        for k, q in alloc["quality"].items():
            own = q.get("vs_own_objective_optimum", {}).get("max_abs_dtau_N")
            md.append(
                f"| {k} | {q['returned']} | {q['feasible']} | {q['max_wrench_residual']:.1e} | "
                f"{q['max_bound_violation_N']:.1e} | {q.get('max_norm2_excess_vs_proxsuite_N2', float('nan')):.2e} | "
                f"{'' if own is None else f'{own:.1e}'} |"
            )
        md += [
            "",
            "Pairwise max |Δτ| [N] (problems both solved):",
            "",
            "| pair | problems | max |Δτ| [N] |",
            "|---|---|---|",
        ]
        for pair, v in alloc["agreement"].items():
            if v["max_abs_dtau_N"] is not None:
                md.append(f"| {pair} | {v['problems']} | {v['max_abs_dtau_N']:.2e} |")
        fails = alloc["quality"].get("quadprog", {}).get("failures_with_pinned_cables_as_box_rows")
        if fails:
            md.append(
                f'\nquadprog with cable 2 pinned (lower = upper = 1 N) as two box rows reports "constraints are '
                f'inconsistent" on {fails} problems; the timed variant passes pinned cables as equality rows.'
            )
    micro = raw.get("micro", {}).get("micro")
    results["micro"] = micro
    if micro:
        md += [
            "",
            "## Micro-benchmarks behind the suggestions (back-to-back, warm caches)",
            "",
            "| item | median | p99 | n |",
            "|---|---|---|---|",
        ]
        for k, v in micro.items():
            if isinstance(v, dict):
                md.append(
                    f"| {k.removesuffix('_s')} | {fmt_seconds(v['median'])} | {fmt_seconds(v['p99'])} | {v['n']} |"
                )
    prof = results.get("profiles")
    if prof:
        md += ["", "## Profiles (top entries; full text in bench/profiles/)", ""]
        for name, p in (prof.get("in_process") or {}).items():
            md.append(
                f"- **{name}** (pyinstrument, {p['duration_s']:.2f} s, load {p['load_average'][0]}): inclusive "
                + "; ".join(f"`{k}` {v * 100:.0f}%" for k, v in p["inclusive"][:6])
                + " — self "
                + "; ".join(f"`{k}` {v * 100:.0f}%" for k, v in p["self"][:6])
            )
        for mode, p in (prof.get("stack") or {}).items():
            md.append(
                f"- **{mode} stack** (py-spy {p['rate_hz']} Hz for {p['seconds']} s, load {p['load_average'][0]}):"
            )
            for node, q in p["nodes"].items():
                md.append(
                    f"  - {node}: busy {q['busy_fraction_of_one_core']:.2f} core; self "
                    + "; ".join(f"`{k}` {v * 100:.0f}%" for k, v in q["self"][:5])
                )
    md += [
        "",
        "## Reproduce",
        "",
        "Everything: `scripts/bench.sh` (about 2-2.5 minutes). Per figure, the `command` field of "
        "each row in results.json; the stack figures need a private ROS domain (bench_stack.py reserves one).",
        "",
    ]
    seen = []
    for r in rows:
        if r["command"] and r["command"] not in seen:
            seen.append(r["command"])
    md += [f"- `{c}`" for c in seen]
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text("\n".join(md) + "\n")
    print(f"wrote {out / 'results.json'} and {out / 'results.md'}")


if __name__ == "__main__":
    main()
