"""Plant node safety wiring over DDS (issue 7): emergency_stop service and topic latch SAFE_HOLD
until released, out-of-range commands are clamped, malformed ones rejected, the watchdog trips
when commands stop; everything reported on /diagnostics (realtime, sim backend)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from plant_probe import PlantProbe
from ros_harness import node_command, processes, ros_peer, spin_until
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from cdpr_common.messages import tensions_to_msg
from cdpr_common.node import subscriber_qos
from cdpr_model.scenario import load_scenario
from cdpr_sim.simulator import PlantSimulator

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

HOLD = PlantSimulator(load_scenario("free")).hold_tensions()


def test_emergency_stop_clamp_reject_and_watchdog_through_the_node():
    params = {"scenario": "free", "mode": "realtime", "stop_at_end": False}
    with ros_peer("plant_safety_test") as (node, ex), processes(node_command("cdpr_sim.plant_node", params)) as procs:
        efforts: list[np.ndarray] = []
        node.create_subscription(
            JointState, "/cdpr/cable_states", lambda m: efforts.append(np.array(m.effort)), subscriber_qos("realtime")
        )
        probe = PlantProbe(node, ex)
        state_stamps, diags, latest = probe.state_stamps, probe.diags, probe.latest
        pub = probe.commands
        estop_topic = node.create_publisher(Bool, "/cdpr/emergency_stop", 10)
        estop = node.create_client(SetBool, "/cdpr/emergency_stop")
        assert estop.wait_for_service(timeout_sec=20.0), "no emergency_stop service"
        command = HOLD.copy()
        command[0] += 0.5

        def stream(seconds: float, stamp: int | None = None) -> int:
            """`command` for `seconds`, stamped fresh (newest state) or with `stamp`."""
            return probe.stream(seconds, command, None if stamp is None else (lambda: stamp))

        assert spin_until(ex, lambda: len(efforts) > 10 and len(state_stamps) > 10, 20.0, procs)
        stream(0.5, stamp=0)  # unstamped commands are not fresh: rejected, the plant stays in SAFE_HOLD
        assert spin_until(ex, lambda: int(latest("safety.stale_commands") or 0) > 0, 3.0, procs)
        assert latest("safety.state") == "SAFE_HOLD" and int(latest("safety.commands")) == 0
        # commands stamped with the latest state: the plant reports the loop latency, > 0
        # (in its 1 Hz diagnostics: stream until a report covers 40 of them)
        sent = probe.stream_until(lambda: int(latest("loop_latency.samples") or 0) >= 40, command)
        assert latest("safety.state") == "NORMAL"
        assert 40 <= int(latest("loop_latency.samples")) <= sent
        assert 0.0 < float(latest("loop_latency.median_s")) <= float(latest("loop_latency.p99_s")) < 0.25
        np.testing.assert_allclose(efforts[-1], command, atol=1e-12)
        future = estop.call_async(SetBool.Request(data=True))
        assert spin_until(ex, future.done, 5.0) and future.result().success and "ESTOP" in future.result().message
        stream(0.5)  # commands keep coming but are not applied
        assert latest("safety.state") == "ESTOP" and int(latest("safety.estops")) == 1
        assert any(d.get("safety.state") == "ESTOP" and d["_level"] == DiagnosticStatus.ERROR for d in diags)
        assert abs(efforts[-1][0] - command[0]) > 1e-3, "the command was applied during ESTOP"
        estop_topic.publish(Bool(data=False))  # a topic message never releases
        future = estop.call_async(SetBool.Request(data=False))  # nor the service without the token
        assert spin_until(ex, future.done, 5.0) and not future.result().success and "token" in future.result().message
        probe.stream_until(lambda: int(latest("count.estop_release_refused") or 0) >= 2, command)
        assert latest("safety.state") == "ESTOP" and int(latest("count.estop_release_refused")) == 2
        wrong = subprocess.run(
            [sys.executable, "-m", "cdpr_bringup", "estop", "off"],
            capture_output=True,
            text=True,
            timeout=60,
            env=dict(os.environ, CDPR_OPERATOR_TOKEN="guess"),
        )
        assert wrong.returncode == 1 and "refused" in wrong.stderr, wrong.stderr
        released = subprocess.run(
            [sys.executable, "-m", "cdpr_bringup", "estop", "off"], capture_output=True, text=True, timeout=60
        )
        assert released.returncode == 0 and "released" in released.stdout, released.stderr
        spin_until(ex, lambda: False, 0.5, procs)  # drain the states queued while the CLI ran
        probe.stream_until(lambda: latest("safety.state") == "NORMAL", command)
        assert latest("safety.state") == "NORMAL"
        np.testing.assert_allclose(efforts[-1], command, atol=1e-12)
        estop_topic.publish(Bool(data=True))  # the topic engages
        probe.stream_until(lambda: int(latest("safety.estops") or 0) >= 2, command)
        assert latest("safety.state") == "ESTOP" and int(latest("safety.estops")) == 2
        assert (
            subprocess.run(
                [sys.executable, "-m", "cdpr_bringup", "estop", "off"], capture_output=True, timeout=60
            ).returncode
            == 0
        )
        spin_until(ex, lambda: False, 0.5, procs)
        too_high = HOLD.copy()
        too_high[3] = 180.0
        pub.publish(tensions_to_msg(too_high, state_stamps[-1]))
        pub.publish(tensions_to_msg(np.full(7, 10.0), state_stamps[-1]))  # malformed
        counted = ("safety.clamped_commands", "safety.rejected_commands")
        probe.stream_until(lambda: all(int(latest(k) or 0) >= 1 for k in counted), command)  # a 1 Hz report of them
        assert int(latest("safety.clamped_commands")) >= 1 and int(latest("safety.rejected_commands")) >= 1
        assert int(latest("rejected.tension_cmd")) >= 1
        assert max(float(e.max()) for e in efforts) <= 100.0
        tripped = lambda: latest("safety.state") == "SAFE_HOLD" and int(latest("safety.watchdog_trips") or 0) >= 1  # noqa: E731
        assert spin_until(ex, tripped, 20.0, procs)  # commands stop: watchdog
        assert latest("safety.state") == "SAFE_HOLD" and int(latest("safety.watchdog_trips")) == 1
        assert float(latest("safety.command_age_at_engage_s")) < 0.15


def plant_peer(name: str):
    params = {"scenario": "free", "mode": "realtime", "stop_at_end": False}
    return ros_peer(name), processes(node_command("cdpr_sim.plant_node", params))


def test_commands_stamped_in_2100_or_1970_are_rejected_and_the_watchdog_engages():
    """Issue 17 item 5: stale or invented stamps must not count as a live controller."""
    peer, plant = plant_peer("plant_freshness_test")
    with peer as (node, ex), plant as procs:
        probe = PlantProbe(node, ex)
        states, latest = probe.state_stamps, probe.latest

        def stream(seconds: float, stamp_of) -> None:
            probe.stream(seconds, HOLD, stamp_of)

        assert spin_until(ex, lambda: len(states) > 10, 20.0, procs)
        stream(1.0, lambda: states[-1])  # a live controller: NORMAL
        assert spin_until(ex, lambda: latest("safety.state") == "NORMAL", 3.0, procs)
        year_2100 = 4_102_444_800 * 10**9
        stream(1.5, lambda: year_2100)  # only 2100-stamped commands now: the watchdog must trip
        assert spin_until(
            ex,
            lambda: latest("safety.state") == "SAFE_HOLD" and int(latest("safety.watchdog_trips") or 0) == 1,
            3.0,
            procs,
        )
        stream(1.2, lambda: 1)  # 1970
        stream(1.2, lambda: states[-1] - 10**9)  # not the stamp of any published state
        assert spin_until(
            ex,
            lambda: latest("safety.state") == "SAFE_HOLD" and int(latest("safety.stale_commands") or 0) >= 100,
            3.0,
            procs,
        )
        assert int(latest("rejected.tension_cmd_stale")) == int(latest("safety.stale_commands"))


def test_the_plant_keeps_its_rate_under_a_1_khz_emergency_stop_flood():
    """Issue 17 item 4: toggling emergency_stop at 1 kHz (v1: plant at 6 Hz, 661 ms gaps)."""
    peer, plant = plant_peer("plant_estop_flood_test")
    with peer as (node, ex), plant as procs:
        probe = PlantProbe(node, ex)
        states, diags = probe.state_stamps, probe.diags
        estop_topic = node.create_publisher(Bool, "/cdpr/emergency_stop", 1000)
        assert spin_until(ex, lambda: len(states) > 10 and estop_topic.get_subscription_count() > 0, 20.0, procs)
        before = len(states)
        spin_until(ex, lambda: False, 2.0, procs)  # the yardstick: the same plant, same machine, no flood
        quiet_rate = received_rate(states[before:])
        first, sent, toggle = len(states), 0, True
        start = time.monotonic()
        while time.monotonic() - start < 3.0:
            target = int((time.monotonic() - start) * 1000.0)
            while sent < target:
                estop_topic.publish(Bool(data=toggle))
                toggle, sent = not toggle, sent + 1
            ex.spin_once(timeout_sec=0.0005)
        spin_until(ex, lambda: False, 1.5, procs)
        window = states[first:]
        rate = received_rate(window)
        gaps = np.diff(window) * 1e-9
        print(
            f"\n{sent} e-stop messages in 3 s; plant state at {rate:.1f} Hz (before the flood {quiet_rate:.1f} Hz),"
            f" largest gap {gaps.max() * 1e3:.1f} ms"
        )
        assert sent >= 2900
        # a ratio in one run, not a wall-clock threshold: a busy machine slows both windows alike,
        # the v1 regression (6 Hz under the flood) fails it by far
        assert rate >= 0.9 * quiet_rate, f"plant at {rate:.1f} Hz under the flood, {quiet_rate:.1f} Hz before it"
        estops = next(d["safety.estops"] for d in reversed(diags) if "safety.estops" in d)
        assert estops == "1"  # engaged once; the releases were refused
        refused = int(
            next(d["count.estop_release_refused"] for d in reversed(diags) if "count.estop_release_refused" in d)
        )
        assert refused >= 1000


def received_rate(stamps: list[int]) -> float:
    """States received per second of plant time [Hz]: (count - 1) / span of their stamps [ns]."""
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
