"""Fault-injection relay (issue 7): the injector's statistics, and the realtime stack under
transport faults on tension_cmd and state.

The stack runs once with two relays: allocator -> tension_cmd_raw -> relay -> tension_cmd ->
plant, and plant -> state -> relay -> state_relayed -> controller, allocator (the collision
nodes and the monitor read the true /cdpr/state). The scenario is a shuttle (scenario "free" with the
way-points p0 -> M -> p0 -> M ..., M half-way to W1, 1.5 s minimum-jerk segments: peak speed
0.35 m/s like the reference's first segment), so every level gets the same motion: one WINDOW of
3 s (out and back) per row of LEVELS, the relay levels being changed at runtime (SetParameters)
at the window boundaries, measured from the controller's first reference. Measured per window:
max and RMS position error |p_ref - p| (state and reference paired by stamp), control ticks
(references), the controller's stale ticks (controller_status with QP_STALE_INPUT), the plant's
SAFE_HOLD trips (diagnostics safety.watchdog_trips) and the relay's counters.
Documented limits (asserted): on tension_cmd up to 20 % drop, 20 ms delay, 20 % duplicate + 20 %
reorder; on state up to 20 % drop and 10 ms delay: the stack stays stable (>= 80 % of the
control ticks, max error <= MAX_ERROR_WITHIN: bounded, an unstable loop leaves by metres; at most
one SAFE_HOLD trip, which the scheduling of a busy 2-core machine alone can cause). The accuracy
figures of the table (about 1 to 4 mm on a quiet machine) are measurements, not assertions.
Beyond: a state delay of 30 ms
(the allocator refuses commands older than max_command_age = 30 ms against the newest bounds)
and of 60 ms (> the controller's max_state_age 50 ms) must be reported (controller stale ticks,
allocator refusals or the plant's SAFE_HOLD). The table is printed (it goes in the README).
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from ros_harness import processes, ros_peer, spin_until

from cdpr_bringup.orchestration.fault_relay import FaultInjector, FaultLevels
from cdpr_common.node import ConfigError
from cdpr_model.description import bundled_config
from cdpr_model.scenario import scenario_path

sys.path.insert(0, str(Path(__file__).resolve().parent / "helpers"))
from realtime_stack import Monitor, graph_ready, plant_command, relay_command, stack_commands


# ---- the injector (pure) -----------------------------------------------------------------------
@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_injector_rates_order_and_seed():
    n = 20000
    drop = FaultInjector(FaultLevels(drop=20.0), seed=3)
    out = [item for k in range(n) for _, item in drop.feed(k, 0.0)]
    assert abs(1 - len(out) / n - 0.20) < 0.01 and out == sorted(out)
    dup = FaultInjector(FaultLevels(duplicate=10.0), seed=3)
    out = [item for k in range(n) for _, item in dup.feed(k, 0.0)]
    assert abs(len(out) / n - 1.10) < 0.01 and sorted(set(out)) == list(range(n))
    reorder = FaultInjector(FaultLevels(reorder=50.0), seed=4)
    out = [item for k in range(n) for _, item in reorder.feed(k, 0.0)]
    out += [item for _, item in reorder.release_held(1.0, 0.1)]
    assert sorted(out) == list(range(n))  # nothing lost or duplicated
    displaced = [abs(v - i) for i, v in enumerate(out)]
    # adjacent swaps only; a held message pairs with the next one, which is never held itself:
    # the fraction of displaced messages is 2p / (1 + p)
    assert max(displaced) == 1 and abs(np.mean(displaced) - 2 * 0.5 / 1.5) < 0.02
    delayed = FaultInjector(FaultLevels(delay=0.02))
    assert delayed.feed("x", 5.0) == [(pytest.approx(5.02), "x")]
    first = [len(FaultInjector(FaultLevels(drop=30.0), seed=9).feed(k, 0.0)) for k in range(100)]
    again = [len(FaultInjector(FaultLevels(drop=30.0), seed=9).feed(k, 0.0)) for k in range(100)]
    assert first == again
    with pytest.raises(ConfigError, match="drop"):
        FaultInjector(FaultLevels(drop=120.0))


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_reorder_releases_a_held_message_after_the_timeout():
    inj = FaultInjector(FaultLevels(reorder=100.0), seed=0)
    assert inj.feed("a", 0.0) == []
    assert inj.release_held(0.05, 0.1) == []
    assert inj.release_held(0.2, 0.1) == [(0.2, "a")]


# ---- the stack under faults --------------------------------------------------------------------
SEGMENT = 1.5  # s, one minimum-jerk segment
WINDOW = 2 * SEGMENT  # s per level: out and back
MAX_ERROR_WITHIN = 0.025  # m: stability bound within the documented levels (not an accuracy claim)
STALE = 4  # cdpr_msgs/ControllerStatus.QP_STALE_INPUT
# (label, relay topic, levels, within documented limits); the level beyond the limits goes last
LEVELS = [
    ("warm-up (none)", "tension_cmd", {}, None),  # start-up transient, not asserted
    ("none", "tension_cmd", {}, True),
    ("drop 5%", "tension_cmd", {"drop": 5}, True),
    ("drop 20%", "tension_cmd", {"drop": 20}, True),
    ("delay 5 ms", "tension_cmd", {"delay_ms": 5}, True),
    ("delay 20 ms", "tension_cmd", {"delay_ms": 20}, True),
    ("duplicate 20% + reorder 20%", "tension_cmd", {"duplicate": 20, "reorder": 20}, True),
    ("drop 20%", "state", {"drop": 20}, True),
    ("delay 10 ms", "state", {"delay_ms": 10}, True),
    # the allocator refuses a wrench_cmd more than max_command_age (30 ms) older than the newest
    # bounds (computed from the undelayed state): no tensions -> the plant's watchdog
    ("delay 30 ms (> allocator max_command_age 30 ms)", "state", {"delay_ms": 30}, False),
    ("delay 60 ms (> controller max_state_age 50 ms)", "state", {"delay_ms": 60}, False),
]


def shuttle_scenario(path: Path, segments: int) -> Path:
    data = yaml.safe_load(scenario_path("free").read_text())
    start = np.array(data["start"]["position"], dtype=float)
    middle = start + 0.5 * (np.array(data["trajectory"]["waypoints"][0], dtype=float) - start)
    data["name"] = "shuttle"
    data["robot"] = str(bundled_config("craft.yaml"))
    data["trajectory"]["waypoints"] = [(middle if k % 2 == 0 else start).round(6).tolist() for k in range(segments)]
    data["trajectory"]["segment_durations"] = [SEGMENT] * segments
    data["duration"] = SEGMENT * segments
    path.write_text(yaml.safe_dump(data))
    return path


def set_levels(node, ex, relay: str, levels: dict) -> None:
    """All four fault levels of `relay` (0 unless given), by a SetParameters call."""
    client = node.create_client(SetParameters, f"/cdpr/{relay}/set_parameters")
    assert client.wait_for_service(timeout_sec=10.0), f"{relay}: no parameter service"
    request = SetParameters.Request(
        parameters=[
            Parameter(
                name=k,
                value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(levels.get(k, 0.0))),
            )
            for k in ("drop", "duplicate", "reorder", "delay_ms")
        ]
    )
    future = client.call_async(request)
    assert spin_until(ex, future.done, 5.0), f"{relay}: SetParameters timed out"
    assert all(r.successful for r in future.result().results), future.result()
    node.destroy_client(client)


@pytest.mark.ros
def test_stack_under_transport_faults_stays_stable_within_documented_levels(tmp_path, capsys):
    scenario = str(shuttle_scenario(tmp_path / "shuttle.yaml", 2 * len(LEVELS) + 2))
    relays = [
        relay_command("relay_tension_cmd", "tension_cmd_raw", "tension_cmd", "cdpr_msgs/msg/CableTensions", seed=1),
        relay_command("relay_state", "state", "state_relayed", "cdpr_msgs/msg/PlatformState", seed=2),
    ]
    # the relayed state feeds the control loop; the collision nodes keep the plant's state (in
    # realtime the detector pairs cable_states with the latest state: a state one relay hop late
    # reads as a length residual of speed x lag, i.e. a false cable contact)
    remaps = {
        "controller": ["state:=state_relayed"],
        "allocator": ["state:=state_relayed", "tension_cmd:=tension_cmd_raw"],
    }
    rows = []
    with ros_peer("fault_monitor") as (node, ex), processes(*stack_commands(scenario, remaps=remaps), *relays) as procs:
        mon = Monitor(node)

        def ready() -> bool:
            return (
                graph_ready(node, 1)
                and node.count_subscribers("/cdpr/state_relayed") >= 2
                and node.count_subscribers("/cdpr/tension_cmd_raw") >= 1
            )

        assert spin_until(ex, ready, 30.0, procs), "stack did not come up"
        with processes(plant_command(scenario, 120.0)) as (plant,):
            watched = [*procs, plant]
            assert spin_until(ex, lambda: bool(mon.references), 20.0, watched), "the controller did not start"
            first = min(mon.references)
            started = time.monotonic() - (time.time_ns() - first) * 1e-9  # the first reference's time, monotonic
            for i, (label, topic, levels, within) in enumerate(LEVELS):
                begin = started + i * WINDOW
                spin_until(ex, lambda due=begin: time.monotonic() >= due, WINDOW + 5.0, watched)
                for relay in ("relay_tension_cmd", "relay_state"):
                    set_levels(node, ex, relay, levels if relay == f"relay_{topic}" else {})
                rows.append([label, topic, levels, within, begin])
            end = started + len(LEVELS) * WINDOW
            spin_until(ex, lambda: time.monotonic() >= end + 1.3, len(LEVELS) * WINDOW + 10.0, watched)
        for row in rows:
            label, topic, levels, within, begin = row
            stop = begin + WINDOW
            start_ns = first + round((begin - started) * 1e9)
            errors = mon.errors_between(start_ns, start_ns + round(WINDOW * 1e9))
            relay = f"/cdpr/relay_{topic}"
            row.append(
                {
                    "max_error_mm": float(np.max(errors)) * 1e3 if errors.size else math.nan,
                    "rms_error_mm": float(np.sqrt(np.mean(errors**2))) * 1e3 if errors.size else math.nan,
                    "ticks": int(errors.size),
                    "gap_ms": mon.longest_state_gap(start_ns, start_ns + round(WINDOW * 1e9)) * 1e3,
                    "command_age_ms": max((age for a, age in mon.command_ages if begin <= a < stop), default=math.nan)
                    * 1e3,
                    "stale": sum(1 for a, q in mon.statuses if begin <= a < stop and q == STALE),
                    # a fault switched at `begin` trips the watchdog within stale detection + 0.1 s
                    "safe_hold": mon.value_at("/cdpr/plant", "safety.watchdog_trips", stop + 0.5)
                    - mon.value_at("/cdpr/plant", "safety.watchdog_trips", begin + 0.5),
                    "refused": mon.value_at("/cdpr/allocator", "rejected.wrench_cmd_stale", stop + 1.1)
                    - mon.value_at("/cdpr/allocator", "rejected.wrench_cmd_stale", begin + 1.1),
                    "relay": {
                        k: mon.value_at(relay, f"count.{k}", stop + 1.1)
                        - mon.value_at(relay, f"count.{k}", begin + 1.1)
                        for k in ("in", "dropped", "duplicated", "reordered")
                    },
                }
            )
        controller_total = mon.latest_values("/cdpr/controller").get("count.stale_inputs", "0")
    table = [
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {WINDOW:g} s window per level, "
        f"{int(WINDOW * 50)} control ticks expected; controller count.stale_inputs total {controller_total}",
        "",
        "| fault | topic | max error [mm] | RMS error [mm] | control ticks | controller stale ticks "
        "| allocator refused (~1 s blur) | plant SAFE_HOLD trips | longest state gap [ms] "
        "| oldest tension_cmd at arrival [ms] | relay in/dropped/dup/reordered (~1 s blur) | documented |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, topic, _levels, within, _begin, r in rows:
        c = r["relay"]
        table.append(
            f"| {label} | {topic} | {r['max_error_mm']:.2f} | {r['rms_error_mm']:.2f} | {r['ticks']} | "
            f"{r['stale']} | {r['refused']:.0f} | {r['safe_hold']:.0f} | {r['gap_ms']:.0f} | "
            f"{r['command_age_ms']:.0f} | {c['in']:.0f}/{c['dropped']:.0f}/{c['duplicated']:.0f}/"
            f"{c['reordered']:.0f} | {'-' if within is None else 'within' if within else 'beyond'} |"
        )
    text = "\n".join(table)
    with capsys.disabled():
        print("\n" + text)
    for label, topic, _levels, within, _begin, r in rows:
        if within is None:
            continue
        if within:
            assert r["ticks"] >= 0.8 * WINDOW * 50, f"{label} on {topic}: {r['ticks']} control ticks\n{text}"
            assert r["max_error_mm"] <= MAX_ERROR_WITHIN * 1e3, f"{label} on {topic}: unstable\n{text}"
            assert r["safe_hold"] <= 1, f"{label} on {topic}: the plant fell back to SAFE_HOLD repeatedly\n{text}"
        else:  # beyond: the stack must say so (stale ticks, refused commands or the plant's SAFE_HOLD)
            assert r["stale"] + r["refused"] + r["safe_hold"] > 0, (
                f"{label} on {topic}: beyond the limits, unreported\n{text}"
            )
    by_label = {(label, topic): r for label, topic, _, _, _, r in rows}
    assert by_label[("drop 20%", "tension_cmd")]["relay"]["dropped"] > 0  # the faults were really injected
    assert by_label[("duplicate 20% + reorder 20%", "tension_cmd")]["relay"]["reordered"] > 0
