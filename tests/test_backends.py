"""Plant backends (issue 7): SocketBackend against a real drive_emulator process over localhost
TCP (commands through, measurements back, connection loss detected, reconnection), the gateway
protocol's validation, and the plant node with backend:=socket in realtime."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
import pytest
from ros_harness import node_command, processes, ros_peer, spin_until

from cdpr_model.scenario import load_scenario
from cdpr_sim.backends import (
    BackendError,
    ProtocolError,
    SimBackend,
    SocketBackend,
    command_frame,
    command_from_frame,
    decode_frame,
    encode_frame,
    measurement_frame,
    measurement_from_frame,
)
from cdpr_sim.simulator import PlantSimulator

HOLD = PlantSimulator(load_scenario("free")).hold_tensions()


def start_emulator(port: int = 0, scenario: str = "free") -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "cdpr_sim.drive_emulator", "--port", str(port), "--scenario", scenario],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    line = proc.stdout.readline()
    match = re.search(r"listening on [\d.]+:(\d+)", line)
    assert match, f"emulator did not start: {line!r} {proc.stderr.read() if proc.poll() is not None else ''}"
    return proc, int(match.group(1))


@contextmanager
def emulator(port: int = 0, scenario: str = "free"):
    proc, port = start_emulator(port, scenario)
    try:
        yield proc, port
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


def wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_protocol_frames_round_trip_exactly_and_malformed_frames_are_refused():
    sim = PlantSimulator(load_scenario("reference"))
    meas = sim.true_measurement()
    seq, ack, back = measurement_from_frame(decode_frame(encode_frame(measurement_frame(7, 3, meas))), 8)
    assert (seq, ack) == (7, 3)
    for field in ("state", "lengths", "length_rates", "tensions"):
        assert getattr(back, field).tobytes() == getattr(meas, field).tobytes()
    tensions = HOLD + 1e-3 / 7
    assert (
        command_from_frame(decode_frame(encode_frame(command_frame(5, tensions))), 8)[1].tobytes() == tensions.tobytes()
    )
    for bad in (b"not json\n", b"[1, 2]\n", b'{"seq": 1}\n'):
        with pytest.raises(ProtocolError):
            decode_frame(bad)
    good = command_frame(1, HOLD)
    for field, value in (
        ("tensions", [1.0] * 7),
        ("tensions", [float("nan")] * 8),
        ("seq", -1),
        ("tensions", ["1"] * 8),
    ):
        with pytest.raises(ProtocolError, match=field):
            command_from_frame(decode_frame(encode_frame({**good, field: value})), 8)


@pytest.mark.ros
def test_socket_backend_commands_go_through_and_measurements_come_back():
    with emulator() as (_proc, port):
        arrivals = []
        backend = SocketBackend(
            8, port=port, connect_timeout=10.0, on_measurement=lambda: arrivals.append(time.monotonic())
        )
        backend.start()
        try:
            assert backend.server_info["scenario"] == "free" and backend.server_info["rate"] == pytest.approx(100.0)
            first = backend.read()
            np.testing.assert_allclose(first.state[0:3], load_scenario("free").start_position, atol=1e-9)
            command = HOLD + np.linspace(0.0, 0.7, 8) + 1e-3 / 3
            count = backend.measurement_count
            deadline = time.monotonic() + 30.0
            while backend.measurement_count - count < 100 and time.monotonic() < deadline:
                backend.write_tensions(command)
                time.sleep(0.02)
            received = backend.measurement_count - count
            assert received >= 100, f"{received} measurements in 30 s"  # the rate itself: scripts/bench*
            meas = backend.read()
            assert meas.tensions.tobytes() == command.tobytes()  # the drives apply exactly the command
            # the drives acknowledge the last command sent (seq 1 of the session is the auth frame)
            assert wait_for(
                lambda: int(backend.diagnostics()["backend.ack"]) == backend.counts["commands_sent"] + 1, 1.0
            )
            assert meas.time > first.time and np.linalg.norm(meas.state[0:3] - first.state[0:3]) > 1e-4  # it moved
            assert backend.health() == (True, "ok")
            gaps = np.diff(arrivals[-80:])
            print(f"\nmeasurement arrivals: median gap {np.median(gaps) * 1e3:.1f} ms (nominal 10 ms)")
        finally:
            backend.stop()


@pytest.mark.ros
def test_connection_loss_is_detected_reported_and_the_backend_reconnects():
    with emulator() as (proc, port):
        backend = SocketBackend(8, port=port, measurement_timeout=0.1, reconnect_period=0.2)
        backend.start()
        try:
            assert wait_for(lambda: backend.health()[0], 30.0)
            os.killpg(proc.pid, signal.SIGKILL)  # the gateway dies
            proc.wait()
            killed = time.monotonic()
            assert wait_for(lambda: not backend.health()[0], 30.0)
            detected = time.monotonic() - killed
            ok, message = backend.health()
            assert not ok and f"127.0.0.1:{port}" in message and ("lost" in message or "no measurement" in message)
            print(f"\nconnection loss detected after {detected:.3f} s (measurement_timeout 0.1 s)")
            assert wait_for(lambda: backend.counts["connection_losses"] == 1, 30.0)
            backend.write_tensions(HOLD)  # no exception while disconnected; counted
            assert backend.counts["commands_dropped"] >= 1
            with emulator(port) as (_proc2, _):  # a gateway on the same port again
                count = backend.measurement_count
                assert wait_for(lambda: backend.health()[0] and backend.measurement_count > count + 10, 30.0)
                assert backend.counts["reconnects"] == 1
        finally:
            backend.stop()


@pytest.mark.ros
def test_socket_backend_refuses_a_gateway_with_another_cable_count_and_a_missing_gateway():
    with emulator() as (_proc, port), pytest.raises(BackendError, match="cable count"):
        SocketBackend(7, port=port, connect_timeout=2.0).start()
    with pytest.raises(BackendError, match=f"127.0.0.1:{port}"):
        SocketBackend(8, port=port, connect_timeout=0.5).start()


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
def test_sim_backend_steps_like_the_simulator():
    scenario = load_scenario("reference")
    backend, sim = SimBackend(scenario), PlantSimulator(scenario)
    backend.start()
    for k in range(10):
        tau = sim.hold_tensions() + 0.5 * np.sin(k + np.arange(8))
        backend.write_tensions(tau)
        backend.step(scenario.plant_period)
        sim.step(tau)
    assert backend.read().state.tobytes() == sim.measure().state.tobytes() and backend.step_index == 10
    assert backend.wrap_snapshot() is not None and backend.measurement_count == 11


@pytest.mark.ros
def test_plant_node_with_the_socket_backend_publishes_state_at_100_hz_and_reports_a_lost_gateway():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import JointState

    from cdpr_common.messages import stamp_to_ns, tensions_to_msg
    from cdpr_common.node import publisher_qos, subscriber_qos
    from cdpr_msgs.msg import CableTensions, PlatformState

    with emulator() as (emu, port):
        params = {
            "scenario": "free",
            "mode": "realtime",
            "backend": "socket",
            "socket.port": port,
            "stop_at_end": False,
        }
        with (
            ros_peer("socket_backend_test") as (node, ex),
            processes(node_command("cdpr_sim.plant_node", params)) as procs,
        ):
            states, efforts, diags = [], [], []
            node.create_subscription(
                PlatformState,
                "/cdpr/state",
                lambda m: states.append((time.monotonic(), stamp_to_ns(m.header.stamp))),
                subscriber_qos("realtime"),
            )
            node.create_subscription(
                JointState,
                "/cdpr/cable_states",
                lambda m: efforts.append(np.array(m.effort)),
                subscriber_qos("realtime"),
            )
            node.create_subscription(
                DiagnosticArray,
                "/diagnostics",
                lambda m: diags.extend(
                    {kv.key: kv.value for kv in s.values} | {"_level": s.level, "_msg": s.message}
                    for s in m.status
                    if s.name == "/cdpr/plant"
                ),
                10,
            )
            pub = node.create_publisher(CableTensions, "/cdpr/tension_cmd", publisher_qos())
            assert spin_until(ex, lambda: len(states) > 20, 20.0, procs), "no state from the plant"
            command = HOLD + 0.25
            applied = lambda values: bool(efforts) and np.allclose(efforts[-1], values, atol=1e-12, rtol=0)  # noqa: E731
            t0, sent = time.monotonic(), time.monotonic()
            first = len(states)
            window = lambda: [s for s in states[first:] if s[0] >= t0 + 0.5]  # noqa: E731
            while len(window()) < 100 or not applied(command):
                assert time.monotonic() - t0 < 60.0, f"{len(window())} states; last tensions {efforts[-1:]}"
                ex.spin_once(timeout_sec=0.005)
                if time.monotonic() - sent >= 0.02:
                    pub.publish(tensions_to_msg(command, states[-1][1]))  # stamped with the latest state (fresh)
                    sent = time.monotonic()
            window = window()
            rate = (len(window) - 1) / (window[-1][0] - window[0][0])
            # one state per drive frame (10 ms): the stamps step by the drive period; the receive rate
            # (wall clock, load-dependent) is only printed
            assert np.median(np.diff([s[1] for s in window])) == pytest.approx(10_000_000, rel=0.1), (
                f"state at {rate:.1f} Hz"
            )
            stamps = [s[1] for s in states]
            assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
            np.testing.assert_allclose(efforts[-1], command, atol=1e-12)  # the drives apply the command
            assert spin_until(
                ex,
                lambda: any(d.get("safety.state") == "NORMAL" and d.get("backend.connected") == "True" for d in diags),
                30.0,
            )
            os.killpg(emu.pid, signal.SIGKILL)  # gateway lost
            killed = time.monotonic()
            assert spin_until(
                ex,
                lambda: any("connection lost" in d["_msg"] or "no measurement" in d["_msg"] for d in diags),
                30.0,
                procs,
            )
            lost = next(d for d in diags if "connection lost" in d["_msg"] or "no measurement" in d["_msg"])
            assert lost["_level"] == DiagnosticStatus.ERROR and str(port) in lost["_msg"]
            print(
                "\ngateway loss reported on /diagnostics "
                f"{time.monotonic() - killed:.3f} s after kill -9; state at {rate:.1f} Hz"
            )
            count = len(states)
            spin_until(ex, lambda: False, 0.5)
            assert len(states) - count <= 1, "state kept flowing without drives"
            assert procs[0].poll() is None  # the plant keeps running (reconnecting), like a driver


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
@pytest.mark.ros
def test_socket_backend_refuses_lockstep_naming_the_parameter():
    res = subprocess.run(
        node_command("cdpr_sim.plant_node", {"backend": "socket", "mode": "lockstep"}), capture_output=True, timeout=30
    )
    assert res.returncode == 2 and b"backend" in res.stderr and b"lockstep" in res.stderr
    res = subprocess.run(
        node_command("cdpr_sim.plant_node", {"backend": "can", "mode": "realtime"}), capture_output=True, timeout=30
    )
    assert res.returncode == 2 and b"backend" in res.stderr


@pytest.mark.workers  # no wall-clock assertion: first stage (tests/conftest.py)
@pytest.mark.ros
def test_drive_emulator_stops_cleanly_on_sigterm_and_sigint():
    for sig in (signal.SIGTERM, signal.SIGINT):
        proc, _port = start_emulator()
        time.sleep(0.3)
        proc.send_signal(sig)
        assert proc.wait(timeout=5) == 0
        assert "stopped" in proc.stderr.read()
