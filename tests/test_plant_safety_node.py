"""Plant node safety wiring over DDS (issue 7): emergency_stop service and topic latch SAFE_HOLD
until released, out-of-range commands are clamped, malformed ones rejected, the watchdog trips
when commands stop; everything reported on /diagnostics (realtime, sim backend)."""
from __future__ import annotations

import time

import numpy as np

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

        def stream(seconds: float, values: np.ndarray = command, age_ns: int | None = None) -> int:
            """Publish `values` at 50 Hz, unstamped or stamped `age_ns` before now; return the count."""
            end, sent, count = time.monotonic() + seconds, 0.0, 0
            while time.monotonic() < end:
                if time.monotonic() - sent >= 0.02:
                    stamp = 0 if age_ns is None else node.get_clock().now().nanoseconds - age_ns
                    pub.publish(tensions_to_msg(values, stamp))
                    sent, count = time.monotonic(), count + 1
                ex.spin_once(timeout_sec=0.005)
            return count

        def latest(key: str) -> str | None:
            return next((d[key] for d in reversed(diags) if key in d), None)

        assert spin_until(ex, lambda: len(efforts) > 10, 20.0, procs)
        stream(0.5)
        assert latest("safety.state") == "NORMAL"
        assert latest("loop_latency.samples") is None  # unstamped commands have no latency
        # commands stamped as if computed from a state 5 ms old: the plant reports >= 5 ms + transport
        # (in its 1 Hz diagnostics: stream until a report covers 40 of them)
        sent, deadline = 0, time.monotonic() + 10.0
        while int(latest("loop_latency.samples") or 0) < 40 and time.monotonic() < deadline:
            sent += stream(0.25, age_ns=5_000_000)
        assert 40 <= int(latest("loop_latency.samples")) <= sent  # only the stamped ones count
        assert 0.005 <= float(latest("loop_latency.median_s")) <= float(latest("loop_latency.p99_s")) < 0.05
        np.testing.assert_allclose(efforts[-1], command, atol=1e-12)
        future = estop.call_async(SetBool.Request(data=True))
        assert spin_until(ex, future.done, 5.0) and future.result().success and "ESTOP" in future.result().message
        stream(0.5)  # commands keep coming but are not applied
        assert latest("safety.state") == "ESTOP" and int(latest("safety.estops")) == 1
        assert any(d.get("safety.state") == "ESTOP" and d["_level"] == DiagnosticStatus.ERROR for d in diags)
        assert abs(efforts[-1][0] - command[0]) > 1e-3, "the command was applied during ESTOP"
        estop_topic.publish(Bool(data=False))  # release via the topic
        stream(0.5)
        assert latest("safety.state") == "NORMAL"
        np.testing.assert_allclose(efforts[-1], command, atol=1e-12)
        estop_topic.publish(Bool(data=True))  # the topic engages too
        stream(0.3)
        assert latest("safety.state") == "ESTOP" and int(latest("safety.estops")) == 2
        future = estop.call_async(SetBool.Request(data=False))
        assert spin_until(ex, future.done, 5.0) and future.result().success
        too_high = HOLD.copy()
        too_high[3] = 180.0
        pub.publish(tensions_to_msg(too_high, 0))
        pub.publish(tensions_to_msg(np.full(7, 10.0), 0))  # malformed
        stream(1.2)  # one 1 Hz diagnostics report at least
        assert int(latest("safety.clamped_commands")) >= 1 and int(latest("safety.rejected_commands")) >= 1
        assert int(latest("rejected.tension_cmd")) >= 1
        assert max(float(e.max()) for e in efforts) <= 100.0
        spin_until(ex, lambda: False, 0.5, procs)  # commands stop: watchdog
        assert latest("safety.state") == "SAFE_HOLD" and int(latest("safety.watchdog_trips")) == 1
        assert float(latest("safety.command_age_at_engage_s")) < 0.15
