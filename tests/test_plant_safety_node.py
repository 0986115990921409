"""Plant node safety wiring over DDS (issue 7): emergency_stop service and topic latch SAFE_HOLD
until released, out-of-range commands are clamped, malformed ones rejected, the watchdog trips
when commands stop; everything reported on /diagnostics (realtime, sim backend)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from cdpr_common.messages import tensions_to_msg
from cdpr_common.node import publisher_qos, subscriber_qos
from cdpr_model.scenario import load_scenario
from cdpr_msgs.msg import CableTensions
from cdpr_sim.simulator import PlantSimulator
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from ros_harness import node_command, processes, ros_peer, spin_until

pytestmark = pytest.mark.ros  # starts DDS participants / node processes (fast tier: -m "not ros")

HOLD = PlantSimulator(load_scenario("free")).hold_tensions()


def test_emergency_stop_clamp_reject_and_watchdog_through_the_node():
    params = {"scenario": "free", "mode": "realtime", "stop_at_end": False}
    with ros_peer("plant_safety_test") as (node, ex), processes(node_command("cdpr_sim.plant_node", params)) as procs:
        efforts: list[np.ndarray] = []
        diags: list[dict] = []
        node.create_subscription(JointState, "/cdpr/cable_states", lambda m: efforts.append(np.array(m.effort)), subscriber_qos("realtime"))
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diags.extend(
            {kv.key: kv.value for kv in s.values} | {"_level": s.level} for s in m.status if s.name == "/cdpr/plant"), 50)
        pub = node.create_publisher(CableTensions, "/cdpr/tension_cmd", publisher_qos())
        estop_topic = node.create_publisher(Bool, "/cdpr/emergency_stop", 10)
        estop = node.create_client(SetBool, "/cdpr/emergency_stop")
        assert estop.wait_for_service(timeout_sec=20.0), "no emergency_stop service"
        command = HOLD.copy()
        command[0] += 0.5

        def stream_until(predicate, timeout: float = 30.0, values: np.ndarray = command, age_ns: int | None = None) -> int:
            """Publish `values` at 50 Hz, unstamped or stamped `age_ns` before now, until predicate()
            (asserted, with a generous timeout); return the count published."""
            deadline, sent, count = time.monotonic() + timeout, 0.0, 0
            while not predicate():
                assert time.monotonic() < deadline, f"condition not reached in {timeout} s; last report {diags[-1:]}"
                if time.monotonic() - sent >= 0.02:
                    stamp = 0 if age_ns is None else node.get_clock().now().nanoseconds - age_ns
                    pub.publish(tensions_to_msg(values, stamp))
                    sent, count = time.monotonic(), count + 1
                ex.spin_once(timeout_sec=0.005)
                assert procs[0].poll() is None, "the plant exited"
            return count

        def latest(key: str) -> str | None:
            return next((d[key] for d in reversed(diags) if key in d), None)

        def applied(values: np.ndarray) -> bool:
            return bool(efforts) and bool(np.allclose(efforts[-1], values, atol=1e-12, rtol=0))

        assert spin_until(ex, lambda: len(efforts) > 10, 30.0, procs)
        stream_until(lambda: latest("safety.state") == "NORMAL" and applied(command))
        assert latest("loop_latency.samples") is None  # unstamped commands have no latency
        # commands stamped as if computed from a state 5 ms old: the plant reports >= 5 ms + transport
        # (in its 1 Hz diagnostics: stream until a report covers 40 of them)
        sent = stream_until(lambda: int(latest("loop_latency.samples") or 0) >= 40, 60.0, age_ns=5_000_000)
        assert 40 <= int(latest("loop_latency.samples")) <= sent  # only the stamped ones count
        # 5 ms of stamp age at least; the upper bound only catches a unit error (speed: scripts/bench*)
        assert 0.005 <= float(latest("loop_latency.median_s")) <= float(latest("loop_latency.p99_s")) < 1.0
        np.testing.assert_allclose(efforts[-1], command, atol=1e-12)
        future = estop.call_async(SetBool.Request(data=True))
        assert spin_until(ex, future.done, 30.0) and future.result().success and "ESTOP" in future.result().message
        # commands keep coming but are not applied
        seen = len(efforts)
        stream_until(lambda: latest("safety.state") == "ESTOP" and len(efforts) > seen + 20)
        assert int(latest("safety.estops")) == 1
        assert any(d.get("safety.state") == "ESTOP" and d["_level"] == DiagnosticStatus.ERROR for d in diags)
        assert abs(efforts[-1][0] - command[0]) > 1e-3, "the command was applied during ESTOP"
        estop_topic.publish(Bool(data=False))  # release via the topic
        stream_until(lambda: latest("safety.state") == "NORMAL" and applied(command))
        estop_topic.publish(Bool(data=True))  # the topic engages too
        stream_until(lambda: latest("safety.state") == "ESTOP")
        assert int(latest("safety.estops")) == 2
        future = estop.call_async(SetBool.Request(data=False))
        assert spin_until(ex, future.done, 30.0) and future.result().success
        too_high = HOLD.copy()
        too_high[3] = 180.0
        pub.publish(tensions_to_msg(too_high, 0))
        pub.publish(tensions_to_msg(np.full(7, 10.0), 0))  # malformed
        stream_until(lambda: int(latest("safety.clamped_commands") or 0) >= 1
                     and int(latest("safety.rejected_commands") or 0) >= 1 and int(latest("rejected.tension_cmd") or 0) >= 1)
        assert max(float(e.max()) for e in efforts) <= 100.0
        assert latest("safety.state") == "NORMAL" and int(latest("safety.watchdog_trips") or 0) == 0
        # commands stop: the watchdog trips, not before its timeout
        assert spin_until(ex, lambda: latest("safety.state") == "SAFE_HOLD", 30.0, procs), "watchdog did not trip"
        assert int(latest("safety.watchdog_trips")) == 1
        assert 0.1 <= float(latest("safety.command_age_at_engage_s")) < 1.0  # watchdog_timeout 0.1 s
