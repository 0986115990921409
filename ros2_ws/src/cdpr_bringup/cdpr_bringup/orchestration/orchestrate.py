"""`cdpr run`: start the stack's nodes as separate OS processes, show progress, stop cleanly.

Each node gets a params file (DIR/params/<node>.yaml), a log (DIR/logs/<node>.log) and its own
process group. With --compose control|control_plant|all, the composed nodes run in one process instead (a node
container, cdpr_common.container: one executor; log DIR/logs/container.log, and logs/<node>.log of
each of its nodes is a link to it); names, topics, parameters and bags are those of separate processes.
The run ends when the plant finishes its scenario (lockstep) or its duration
(realtime); then the other nodes are stopped with SIGINT, the recorder last so that it drains.
A node that dies early fails the run, naming it. Ctrl-C / SIGTERM stops every process and the run
exits with status 130 (the bag is closed by the recorder).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cdpr_common.isolation import die_with_parent, domain_lock_fds, run_environment
from cdpr_control.controllers import CONTROLLER_NAMES as CONTROLLERS  # the registry's names
from cdpr_model.description import read_yaml
from cdpr_model.scenario import load_scenario, scenario_path


@dataclass(frozen=True)
class StackNode:
    """One node of the stack: its Python module (`python -m`, in package module.split('.')[0]),
    its node class in that module (the node container's plugin "module:Class") and the console
    script `ros2 run <package>` finds it under (setup.py entry point `executable = module:main`)."""

    module: str
    node_class: str
    executable: str

    @property
    def package(self) -> str:
        return self.module.split(".")[0]

    @property
    def plugin(self) -> str:
        return f"{self.module}:{self.node_class}"


# node name -> StackNode: the one table of the stack's nodes (cdpr run, the container, stack_spec and
# the launch file); tests/test_launch_file.py checks it against the setup.py entry points and classes
STACK_NODES = {
    "state_estimator": StackNode("cdpr_collision.estimator_node", "StateEstimatorNode", "state_estimator"),
    "recorder": StackNode("cdpr_bringup.orchestration.recorder_node", "RecorderNode", "recorder"),
    "collision_detector": StackNode("cdpr_collision.detector_node", "CollisionDetectorNode", "collision_detector"),
    "tension_manager": StackNode("cdpr_collision.manager_node", "TensionManagerNode", "tension_manager"),
    "controller": StackNode("cdpr_control.controller_node", "ControllerNode", "controller"),
    "allocator": StackNode("cdpr_control.allocator_node", "AllocatorNode", "allocator"),
    "plant": StackNode("cdpr_sim.plant_node", "PlantNode", "plant"),
}
# (node name, module); started in this order, the plant last
NODES = tuple(
    (name, STACK_NODES[name].module)
    for name in ("recorder", "collision_detector", "tension_manager", "controller", "allocator", "plant")
)
# started first when the pose is estimated
ESTIMATOR = ("state_estimator", STACK_NODES["state_estimator"].module)
CONTAINER = "container"  # process name of the composed nodes (logs/container.log)
CONTROL_NODES = ("state_estimator", "collision_detector", "tension_manager", "controller", "allocator")
# --compose: the nodes of one container (those the run has). control_plant: the plant too, the
# recorder a process of its own; all: every node. Measured (docs/notes/s5-compose.md, paired with
# separate-process runs): lockstep RTF x1.22 / x1.33 / x1.26 (control / control_plant / all, not
# distinguishable at that load), CPU per control tick x0.76 / x0.67 / x0.49: the recorder belongs inside.
COMPOSED = {
    "none": (),
    "control": CONTROL_NODES,
    "control_plant": (*CONTROL_NODES, "plant"),
    "all": ("recorder", *CONTROL_NODES, "plant"),
}
STATE_SUBSCRIBERS = ("recorder", "collision_detector", "tension_manager", "controller", "allocator")
# recorded topics each node of a lockstep run publishes (cdpr_common.topics names; the plant's backend
# is sim; its sensing-dependent ones are added in node_parameters): the recorder matches them all
# before it subscribes to `state`, the topic whose subscriber count starts the lockstep plant
PUBLISHED_TOPICS = {
    "state_estimator": ("state", "state_estimate"),
    "collision_detector": ("collision",),
    "tension_manager": ("tension_bounds",),
    "controller": ("reference", "wrench_cmd", "controller_status"),
    "allocator": ("tension_cmd",),
    "plant": ("cable_states", "pose", "markers", "sim/wrap", "sim/external_wrench", "/clock"),
}
EXIT_INTERRUPTED = 130


class RunError(RuntimeError):
    """A run that could not complete; the message names the node or option."""


@dataclass
class RunOptions:
    """Options of one run (see `cdpr run --help`)."""

    scenario: str = "reference"
    controller: str = "res_iss_clf_qp"
    management: bool = True
    mode: str = "lockstep"
    out: Path = Path("runs/latest")
    duration: float | None = None
    node_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    progress: bool = True
    start_timeout: float = 60.0
    metrics: bool = True
    namespace: str | None = None  # every node (and its relative topics) under this namespace instead of /cdpr
    ros_args: list[str] = field(default_factory=list)  # extra --ros-args arguments for every node
    domain: int | None = None  # ROS_DOMAIN_ID of the run (None = reserve a free one)
    network: str = "localhost"  # localhost (loopback only) | subnet (multi-host: the caller's environment)
    sensing: str | None = None  # ideal | realistic | realistic_tracker; None = the scenario's `sensing` section
    compose: str = "none"  # none (a process per node) | control | all: nodes in one container (COMPOSED)


def sensing_mode(options: RunOptions, scenario_file: str) -> str:
    """The run's sensing mode (validated): --sensing, else the scenario's, else ideal."""
    from cdpr_sim.sensing import sensing_config_from_dict

    return sensing_config_from_dict(load_scenario(scenario_file).sensing, options.sensing).mode


def run_nodes(options: RunOptions, scenario_file: str) -> tuple[tuple[str, str], ...]:
    """(name, module) of the run's nodes in start order (the plant last)."""
    return ((ESTIMATOR,) if sensing_mode(options, scenario_file) != "ideal" else ()) + NODES


def run_processes(options: RunOptions, scenario_file: str) -> list[tuple[str, tuple[tuple[str, str], ...]]]:
    """(process name, its (node, module)s) in start order: a process per node named after it, the
    nodes of COMPOSED[options.compose] in one process named CONTAINER, started where the first of
    them would be (its nodes are built in the run's node order, the plant last)."""
    composed = COMPOSED[options.compose]
    processes: list[tuple[str, tuple[tuple[str, str], ...]]] = []
    members = tuple(n for n in run_nodes(options, scenario_file) if n[0] in composed)
    for name, module in run_nodes(options, scenario_file):
        if name not in composed:
            processes.append((name, ((name, module),)))
        elif members and name == members[0][0]:
            processes.append((CONTAINER, members))
    return processes


def process_command(
    process: str, members: tuple[tuple[str, str], ...], params_dir: Path, options: RunOptions
) -> list[str]:
    """Command line of one process of the run: `python -m MODULE` for a node of its own, the node
    container (cdpr_common.container) for composed nodes; each node with DIR/params/<node>.yaml."""
    if len(members) == 1 and members[0][0] == process:
        (name, module) = members[0]
        pfile = params_dir / f"{name}.yaml"
        return [sys.executable, "-m", module, "--ros-args", "--params-file", str(pfile), *node_ros_args(options)]
    from cdpr_common.container import Component

    words = [
        w
        for name, module in members
        for w in Component(name, STACK_NODES[name].plugin, (str(params_dir / f"{name}.yaml"),)).arguments()
    ]
    container = [sys.executable, "-m", "cdpr_common.container", "--name", process]
    return [*container, *words, "--ros-args", *node_ros_args(options)]


def _process_label(process: str, members: tuple[tuple[str, str], ...]) -> str:
    """How messages name a process: node 'x', or container 'container' (nodes a, b, ...)."""
    if len(members) == 1 and members[0][0] == process:
        return f"node '{process}'"
    return f"container '{process}' (nodes {', '.join(n for n, _ in members)})"


def _open_logs(logs: Path, process: str, members: tuple[tuple[str, str], ...]):
    """logs/<process>.log, opened for the process; the composed nodes' logs/<node>.log link to it."""
    log = open(logs / f"{process}.log", "w")  # noqa: SIM115 (the node process writes it; closed at shutdown)
    for name, _module in members:
        if name != process:
            (logs / f"{name}.log").symlink_to(f"{process}.log")
    return log


def _params_file(path: Path, params: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}, sort_keys=True))
    return path


def node_parameters(options: RunOptions, scenario_file: str) -> dict[str, dict[str, Any]]:
    """Parameters of every node for this run."""
    lockstep = options.mode == "lockstep"
    # lockstep: only the state estimator follows /clock; the nodes on the input policy take sim time
    # from their inputs' stamps (cdpr_common.policy.InputPolicy.time_ns), the plant is the clock:
    # no /clock callback per plant step in each of them
    common = {"scenario": scenario_file, "mode": options.mode, "use_sim_time": False}
    nodes = run_nodes(options, scenario_file)
    params = {name: dict(common) for name, _ in nodes}
    if ESTIMATOR in nodes:
        params[ESTIMATOR[0]]["use_sim_time"] = lockstep
    sensing = sensing_mode(options, scenario_file)
    if sensing != "ideal":
        params["plant"]["sensing"] = sensing
        params["collision_detector"]["pose_source"] = "estimated"
        params["collision_detector"]["tracker"] = params["state_estimator"]["tracker"] = sensing == "realistic_tracker"
    params["plant"].update(
        {
            "expected_state_subscribers": len(STATE_SUBSCRIBERS),
            "expected_nodes": [n for n, _ in nodes if n != "plant"],
            "start_timeout": options.start_timeout,
            "command_timeout": 30.0,
            "stop_at_end": True,  # a run ends with its scenario; a plant started alone runs until stopped
        }
    )
    if options.duration is not None:
        params["plant"]["duration"] = float(options.duration)
    params["controller"]["controller"] = options.controller
    params["tension_manager"]["management"] = bool(options.management)
    params["recorder"]["output"] = str((options.out / "bag").resolve())
    if lockstep:  # every message after step 0 in the bag: the recorder matched first (recorder_node docstring)
        published = [t for name, _ in nodes for t in PUBLISHED_TOPICS.get(name, ())]
        published += (["sim/state"] if sensing != "ideal" else []) + (["tracker/pose"] if "tracker" in sensing else [])
        params["recorder"].update({"await_publishers": published, "start_timeout": options.start_timeout})
    del params["recorder"]["scenario"]  # not a recorder parameter (undeclared overrides stop a node)
    for node, extra in options.node_params.items():
        if node not in params:
            raise RunError(f"--param: unknown node '{node}'; nodes: {', '.join(params)}")
        params[node].update(extra)
    return params


def node_ros_args(options: RunOptions) -> list[str]:
    """ROS arguments after the params file: the namespace remap, then the user's --ros-args."""
    extra = ["-r", f"__ns:={options.namespace}"] if options.namespace else []
    user = [a for a in options.ros_args if a != "--ros-args"]
    return extra + user


class _Progress:
    """Prints sim time and real-time factor from /clock (lockstep) or state stamps (realtime)."""

    def __init__(self, mode: str, duration: float, enabled: bool, namespace: str = "/cdpr") -> None:
        self.enabled = enabled
        self.duration = duration
        self.sim_time = 0.0
        self.start = time.monotonic()
        self.last_print = 0.0
        self.node = None
        if not enabled:
            return
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node("cdpr_run_progress", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.t0: float | None = None
        if mode == "lockstep":
            from rosgraph_msgs.msg import Clock

            self.node.create_subscription(
                Clock, "/clock", lambda m: self._on_time(m.clock.sec + 1e-9 * m.clock.nanosec), 10
            )
        else:
            from cdpr_msgs.msg import PlatformState

            self.node.create_subscription(
                PlatformState,
                f"{namespace.rstrip('/')}/state",
                lambda m: self._on_time(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec),
                10,
            )

    def _on_time(self, t: float) -> None:
        if self.t0 is None:
            self.t0 = t
            self.start = time.monotonic()
        self.sim_time = t - self.t0

    def poll(self, wait: float) -> None:
        if self.node is None:
            time.sleep(wait)
            return
        end = time.monotonic() + wait
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=max(0.0, end - time.monotonic()))
        now = time.monotonic()
        if now - self.last_print >= 0.5 and self.sim_time > 0:
            rtf = self.sim_time / max(now - self.start, 1e-9)
            print(
                f"\r  sim {self.sim_time:6.2f} / {self.duration:.2f} s   real-time factor {rtf:5.2f}",
                end="",
                file=sys.stderr,
                flush=True,
            )
            self.last_print = now

    def close(self) -> None:
        if self.node is not None:
            import rclpy

            print("", file=sys.stderr)
            self.executor.shutdown()
            self.node.destroy_node()
            rclpy.shutdown(context=self.context)
            self.node = None


def _stop(
    procs: dict[str, subprocess.Popen], names: list[str], timeout: float = 10.0, dump_dir: Path | None = None
) -> None:
    for name in names:
        p = procs.get(name)
        if p is not None and p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    deadline = time.monotonic() + timeout
    for name in names:
        p = procs.get(name)
        if p is None:
            continue
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            _dump_stacks(p, name, dump_dir)
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _dump_stacks(proc: subprocess.Popen, name: str, dump_dir: Path | None) -> None:
    """Before killing a node that did not exit: its threads' stacks (py-spy dump, when installed)
    into dump_dir/<name>.hang.txt, so a hang at shutdown can be diagnosed."""
    import shutil

    spy = shutil.which("py-spy")
    if dump_dir is None or spy is None:
        return
    try:
        res = subprocess.run([spy, "dump", "--pid", str(proc.pid)], capture_output=True, text=True, timeout=20)
        (dump_dir / f"{name}.hang.txt").write_text(res.stdout + res.stderr)
    except (OSError, subprocess.SubprocessError):
        pass


def _log_tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _check_output_directory(out: Path) -> None:
    """Create out/params and out/logs; RunError (one line) when --out is a file or not writable."""
    if out.exists() and not out.is_dir():
        raise RunError(f"--out: {out} is a file, not a directory; choose a directory")
    try:
        for sub in ("params", "logs"):
            (out / sub).mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise RunError(
            f"--out: cannot write the run directory {out}: {exc.strerror or exc}; choose a writable place"
        ) from None


def run(options: RunOptions) -> int:
    """Run the stack once; returns the exit status (0 = complete)."""
    if options.controller not in CONTROLLERS:
        raise RunError(f"--controller: must be one of {', '.join(CONTROLLERS)}, got '{options.controller}'")
    if options.namespace is not None and not (options.namespace.startswith("/") and len(options.namespace) > 1):
        raise RunError(f"--namespace: must be an absolute namespace such as /robot1, got '{options.namespace}'")
    if options.mode not in ("lockstep", "realtime"):
        raise RunError(f"--mode: must be lockstep or realtime, got '{options.mode}'")
    if options.compose not in COMPOSED:
        raise RunError(f"--compose: must be one of {', '.join(COMPOSED)}, got '{options.compose}'")
    scenario_file = str(scenario_path(options.scenario).resolve())
    scenario = load_scenario(scenario_file)  # validates before anything starts
    out = options.out
    if (out / "bag").exists():
        raise RunError(f"--out: {out} already holds a run (bag/ exists); choose a new directory")
    _check_output_directory(out)
    try:  # own domain, loopback only (issue 17); the progress listener of this process joins it
        os.environ.update(run_environment(options.domain, options.network))
    except ValueError as exc:
        raise RunError(str(exc)) from None
    params = node_parameters(options, scenario_file)
    processes = dict(run_processes(options, scenario_file))
    resolved = {
        "options": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(options).items()},
        "scenario": read_yaml(scenario_file, "scenario"),
        "scenario_file": scenario_file,
        "ros_domain_id": int(os.environ["ROS_DOMAIN_ID"]),
        "robot": read_yaml(scenario.robot.source, "robot description") if scenario.robot.source else None,
        "nodes": params,
        "processes": {p: [n for n, _ in members] for p, members in processes.items()},
    }
    (out / "config.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False))
    duration = options.duration or scenario.duration
    procs: dict[str, subprocess.Popen] = {}
    interrupted = {"signal": None}

    def _on_signal(signum, _frame):
        interrupted["signal"] = signum

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    progress = _Progress(options.mode, duration, options.progress, options.namespace or "/cdpr")
    failure: str | None = None
    plant = next(p for p, members in processes.items() if "plant" in dict(members))  # the process holding it
    try:
        for name, _module in run_nodes(options, scenario_file):
            _params_file(out / "params" / f"{name}.yaml", params[name])
        for name, members in processes.items():
            log = _open_logs(out / "logs", name, members)
            procs[name] = subprocess.Popen(
                process_command(name, members, out / "params", options),
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=die_with_parent,
                pass_fds=domain_lock_fds(),  # the nodes hold the run's domain until the last exits
            )
        started = time.monotonic()
        while True:
            if interrupted["signal"] is not None:
                failure = "interrupted"
                break
            if procs[plant].poll() is not None:
                if procs[plant].returncode != 0:
                    failure = (
                        f"{_process_label(plant, processes[plant])} exited with status {procs[plant].returncode}:\n"
                        f"{_log_tail(out / 'logs' / (plant + '.log'))}"
                    )
                break
            dead = [n for n, p in procs.items() if n != plant and p.poll() is not None]
            if dead:
                name = dead[0]
                failure = (
                    f"{_process_label(name, processes[name])} died (exit status {procs[name].returncode}); log "
                    f"{out / 'logs' / (name + '.log')}:\n{_log_tail(out / 'logs' / (name + '.log'))}"
                )
                break
            if options.mode == "realtime" and time.monotonic() - started > duration + options.start_timeout + 30:
                failure = "realtime run did not end in time"
                break
            progress.poll(0.1)
        # drain: the last commands and diagnostics reach the recorder, then stop it last
        if failure is None:
            progress.poll(0.5)
        _stop(procs, [n for n in processes if n not in ("recorder",)], dump_dir=out / "logs")
        _stop(procs, ["recorder"], timeout=20.0, dump_dir=out / "logs")
        bad = [n for n, p in procs.items() if n != plant and p.returncode not in (0, -signal.SIGINT)]
        # stepping complete (plant exited 0) and the recorder closed its bag: a node that had to be
        # killed at shutdown is reported (its stacks in logs/<node>.hang.txt), the run is complete
        hung = [n for n in bad if n != "recorder" and procs[n].returncode == -signal.SIGKILL]
        if failure is None and hung and "recorder" not in bad:
            for name in hung:
                print(
                    f"cdpr run: warning: {_process_label(name, processes[name])} did not exit within 10 s of SIGINT "
                    "and was killed "
                    f"(stacks: {out / 'logs' / (name + '.hang.txt')}); the run and its bag are complete",
                    file=sys.stderr,
                )
            bad = [n for n in bad if n not in hung]
        if failure is None and bad:
            failure = (
                f"{_process_label(bad[0], processes[bad[0]])} exited with status {procs[bad[0]].returncode} "
                f"at shutdown:\n{_log_tail(out / 'logs' / (bad[0] + '.log'))}"
            )
    finally:
        progress.close()
        _stop(procs, list(procs), timeout=5.0)
        for s, handler in old.items():
            signal.signal(s, handler)
    if failure == "interrupted":
        print(f"cdpr run: interrupted; partial bag in {out / 'bag'}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if failure is not None:
        print(f"cdpr run: FAILED: {failure}", file=sys.stderr)
        return 1
    if options.metrics:
        from ..evaluation.metrics import RunDataError, compute_run_metrics

        try:
            metrics = compute_run_metrics(out)
        except RunDataError as exc:
            print(f"cdpr run: the run completed but its bag could not be evaluated: {exc}", file=sys.stderr)
            return 1
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True))
    return 0
