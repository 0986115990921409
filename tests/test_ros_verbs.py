"""Issue 15: a plant started alone (as the README says) keeps running past its scenario and passes
`cdpr check-plant`; `cdpr estop on` (and `cdpr topic pub` on its topic) engages its e-stop; `cdpr node list`; `cdpr param
list|get|set` changes a dynamic threshold in a running controller (seen on its /diagnostics and
in its behaviour) and is refused for a read-only parameter and for an invalid value."""
from __future__ import annotations

import subprocess
import sys

from ros_harness import node_command, processes, ros_peer, spin_until

SHARED_MACHINE = ["--reaction-margin", "0.02"]


def cdpr(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cdpr_bringup", *args], capture_output=True, text=True, timeout=timeout)


def _safety_state(diagnostics: dict, name: str = "/cdpr/plant") -> str | None:
    status = diagnostics.get(name)
    return {kv.key: kv.value for kv in status.values}.get("safety.state") if status is not None else None


def test_standalone_plant_runs_on_and_passes_check_plant():
    from cdpr_msgs.msg import PlatformState

    # As the README starts it, with a 1 s scenario duration: it must not end at 1 s.
    plant = node_command("cdpr_sim.plant_node", {"scenario": "reference", "mode": "realtime", "duration": 1.0})
    with processes(plant) as procs, ros_peer("standalone_probe") as (node, executor):
        stamps: list[int] = []
        node.create_subscription(PlatformState, "/cdpr/state",
                                 lambda m: stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), 100)
        assert spin_until(executor, lambda: len(stamps) > 1 and stamps[-1] - stamps[0] > 2.5e9, 60, procs), \
            "the plant stopped publishing"
        assert procs[0].poll() is None, "the plant ended after its scenario duration"
        res = cdpr("check-plant", "--namespace", "/cdpr", "--duration", "2.0", *SHARED_MACHINE, timeout=120)
        code, out = res.returncode, res.stdout + res.stderr
        assert procs[0].poll() is None, "the plant died during the check"
    assert code == 0, out


def test_estop_node_list_and_params():
    from diagnostic_msgs.msg import DiagnosticArray

    plant = node_command("cdpr_sim.plant_node", {"scenario": "free", "mode": "realtime"})
    controller = node_command("cdpr_control.controller_node", {"scenario": "free", "mode": "realtime"})
    with processes(plant, controller) as procs, ros_peer("verbs_probe") as (node, executor):
        latest: dict = {}

        def on_diag(msg):
            for s in msg.status:
                latest[s.name] = s

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
        assert spin_until(executor, lambda: "/cdpr/plant" in latest and "/cdpr/controller" in latest, 60, procs)
        assert _safety_state(latest) != "ESTOP"

        listed = cdpr("node", "list")
        assert listed.returncode == 0 and {"/cdpr/plant", "/cdpr/controller"} <= set(listed.stdout.split()), listed.stdout

        on = cdpr("estop", "on")
        assert on.returncode == 0, on.stdout + on.stderr
        assert spin_until(executor, lambda: _safety_state(latest) == "ESTOP", 30, procs), _safety_state(latest)
        off = cdpr("estop", "off")
        assert off.returncode == 0, off.stdout + off.stderr
        assert spin_until(executor, lambda: _safety_state(latest) != "ESTOP", 30, procs)
        # the same e-stop through its topic, with `cdpr topic pub`
        pub = cdpr("topic", "pub", "/cdpr/emergency_stop", "std_msgs/msg/Bool", "{data: true}", "--once")
        assert pub.returncode == 0, pub.stdout + pub.stderr
        assert spin_until(executor, lambda: _safety_state(latest) == "ESTOP", 30, procs)
        assert cdpr("estop", "off").returncode == 0
        assert spin_until(executor, lambda: _safety_state(latest) != "ESTOP", 30, procs)
        wrong = cdpr("topic", "pub", "/cdpr/emergency_stop", "std_msgs/msg/Bool", "{dta: true}", "--once")
        assert wrong.returncode == 2 and "dta: no such field" in wrong.stderr, wrong.stderr

        listing = cdpr("param", "list", "/cdpr/controller")
        assert listing.returncode == 0 and "progress_error_limit  (dynamic)" in listing.stdout, listing.stdout
        assert "  controller\n" in listing.stdout  # read-only: no (dynamic) mark
        got = cdpr("param", "get", "/cdpr/controller", "max_state_age")
        assert got.returncode == 0 and float(got.stdout) == 0.05, got.stdout

        changed = cdpr("param", "set", "/cdpr/controller", "max_state_age", "0.08")
        assert changed.returncode == 0, changed.stdout + changed.stderr
        assert float(cdpr("param", "get", "/cdpr/controller", "max_state_age").stdout) == 0.08

        def reported() -> str | None:
            s = latest.get("/cdpr/controller")
            return {kv.key: kv.value for kv in s.values}.get("param.max_state_age") if s else None

        assert spin_until(executor, lambda: reported() == "0.08", 30, procs), reported()

        refused = cdpr("param", "set", "/cdpr/controller", "controller", "pid")
        assert refused.returncode == 1 and "read-only" in refused.stderr, refused.stderr
        invalid = cdpr("param", "set", "/cdpr/controller", "max_state_age", "-1.0")
        assert invalid.returncode == 1 and "max_state_age" in invalid.stderr and "positive" in invalid.stderr
        assert float(cdpr("param", "get", "/cdpr/controller", "max_state_age").stdout) == 0.08
        assert all(p.poll() is None for p in procs)
