"""Node lifecycle shared by every CDPR node: parameters with descriptions, QoS, diagnostics,
rejection counters and a main() wrapper with clean SIGINT/SIGTERM shutdown.

Invalid parameters or YAML stop a node at start-up: the constructor raises ConfigError (or
cdpr_model's DescriptionError), run_node() logs the message, which names the field and the fix,
and exits with status 2.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from cdpr_model.description import DescriptionError
from cdpr_model.scenario import Scenario, load_scenario

from .cdr import stamp_from_cdr, state_from_cdr
from .messages import InvalidMessage
from .topics import DIAGNOSTICS

MODES = ("lockstep", "realtime")
EXIT_CONFIG_ERROR = 2


class ConfigError(ValueError):
    """Invalid node parameter; the message names the parameter and the fix."""


def publisher_qos(depth: int = 1000) -> QoSProfile:
    """Reliable, transient-local, keep-last(depth): late-matched lockstep subscribers get history."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def subscriber_qos(mode: str, depth: int = 1000) -> QoSProfile:
    """Reliable; transient-local in lockstep (no message lost to discovery), volatile in realtime
    (compatible with drivers that publish volatile)."""
    durability = DurabilityPolicy.TRANSIENT_LOCAL if mode == "lockstep" else DurabilityPolicy.VOLATILE
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=durability
    )


def sensor_subscriber_qos(mode: str, depth: int = 1000) -> QoSProfile:
    """Subscriptions of the plant's/driver's measurements (state, cable_states): as
    subscriber_qos in lockstep; best effort in realtime, so that a driver publishing with the
    sensor-data profile (best effort, volatile) is matched as well as a reliable one (the newest
    measurement matters, a lost one is superseded 10 ms later)."""
    qos = subscriber_qos(mode, depth)
    if mode != "lockstep":
        qos.reliability = ReliabilityPolicy.BEST_EFFORT
    return qos


class CdprNode(Node):
    """Base node: declared parameters, scenario loading, diagnostics at 1 Hz, rejection counters."""

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.rejected: Counter[str] = Counter()
        self.counters: Counter[str] = Counter()
        self._diag_values: dict[str, str] = {}
        self._diag_level = DiagnosticStatus.OK
        self._diag_message = "ok"
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._diag_timer = None
        self._finished = False
        # computes the node's last-step values (set_value) when diagnostics are published, so
        # that formatting them is not on every step's path
        self.diagnostic_values: Callable[[], None] | None = None
        self.on_finish: Callable[[], None] | None = None  # run_nodes: ends its spin when set

    # ---- end of a run -----------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """True once the node has ended its run (the plant: run complete or a start/command
        timeout); run_nodes then stops spinning with the node's ``exit_code``."""
        return self._finished

    @finished.setter
    def finished(self, value: bool) -> None:
        self._finished = bool(value)
        if self._finished and self.on_finish is not None:
            self.on_finish()

    # ---- parameters -------------------------------------------------------------------
    def declare(self, name: str, default: Any, description: str, read_only: bool = True) -> Any:
        """Declare a parameter with a description and return its value."""
        descriptor = ParameterDescriptor(description=description, read_only=read_only)
        return self.declare_parameter(name, default, descriptor).value

    def declare_mode(self) -> str:
        mode = self.declare(
            "mode", "lockstep", "Timing mode: lockstep (sim time, exact-stamp inputs) or realtime (wall-clock timers)."
        )
        if mode not in MODES:
            raise ConfigError(f"parameter 'mode': must be one of {', '.join(MODES)}, got '{mode}'")
        return mode

    def declare_scenario(self) -> Scenario:
        """Parameters 'scenario' (bundled name or YAML path) and 'robot_description' (override)."""
        ref = self.declare(
            "scenario", "reference", "Scenario: bundled name (reference, withdraw, push, free) or YAML path."
        )
        robot = self.declare("robot_description", "", "Robot description YAML path; empty = the scenario's robot.")
        scenario = load_scenario(ref)
        if robot:
            from dataclasses import replace

            from cdpr_model.description import load_description

            scenario = replace(scenario, robot=load_description(robot))
        return scenario

    def positive(self, name: str, default: float, description: str) -> float:
        value = self.declare(name, float(default), description)
        if not (isinstance(value, (int, float)) and value > 0):
            raise ConfigError(f"parameter '{name}': must be a positive number, got {value!r}")
        return float(value)

    # ---- diagnostics ------------------------------------------------------------------
    def start_diagnostics(self, period_s: float = 1.0) -> None:
        self._diag_timer = self.create_timer(period_s, self.publish_diagnostics)

    def accept(self, name: str, convert: Callable[..., Any], *args: Any) -> Any:
        """convert(*args) for a received message, or None after rejecting it (counted as `name`)
        when it raises InvalidMessage."""
        try:
            return convert(*args)
        except InvalidMessage as exc:
            self.reject(name, str(exc))
            return None

    def accept_cdr(self, name: str, decode: Callable[..., Any], raw: bytes, *args: Any) -> tuple[int | None, Any]:
        """(stamp [ns], value) = decode(raw, *args) of a serialized message that starts with a
        std_msgs/Header (a `raw=True` subscription, decoded by cdpr_common.cdr without rclpy's
        message objects). value is None after rejecting it (counted once as `name`); stamp is None
        too when even the header is unreadable."""
        try:
            return decode(raw, *args)
        except InvalidMessage as exc:
            self.reject(name, str(exc))
        try:
            return stamp_from_cdr(raw, name, "message"), None
        except InvalidMessage:
            return None, None

    def accept_state_cdr(self, raw: bytes) -> tuple[int | None, Any]:
        """(stamp [ns], x (12,)) of a serialized PlatformState (bit-identical to state_from_msg);
        x is None after rejecting it (counted as 'state'); stamp is None too when unreadable."""
        return self.accept_cdr("state", state_from_cdr, raw)

    def subscribe_input(
        self,
        msg_type: type,
        topic: str,
        decode: Callable[..., Any],
        offer: Callable[[str, int, Any], None],
        qos: QoSProfile,
        *args: Any,
        name: str | None = None,
        keep_rejected: bool = False,
    ) -> Any:
        """A raw subscription of `topic` feeding an input policy: every message goes through
        decode(raw, *args) -> (stamp [ns], value) and on to offer(name, stamp, value) (name: the
        topic's). A rejected message is counted as `name` and dropped, or, with keep_rejected, its
        stamp (when readable) is still offered with value None, so that a lockstep step completes.

        In lockstep, when the node's input policy (`policy`) joins only some stamps (its `stamps`
        filter, e.g. the control ticks), a message of another stamp is decoded and validated (a
        malformed one is counted as rejected, as any other) but not offered (the policy would
        ignore it); its stamp still counts as the newest seen (policy.time_ns), as an offer would."""
        key = name or topic
        accept_cdr = self.accept_cdr
        only: list[Callable[[int], bool] | None] = []  # the policy's stamp filter, read at the first message

        def callback(raw: bytes) -> None:
            stamp, value = accept_cdr(key, decode, raw, *args)
            if not only:  # the policy is built after the subscriptions, before the first spin
                policy = getattr(self, "policy", None)
                only.append(policy.stamps if policy is not None and policy.lockstep else None)
            keep = only[0]
            if keep is not None and stamp is not None and not keep(stamp):
                self.policy.time_ns(stamp)
                return
            if value is not None or (keep_rejected and stamp is not None):
                offer(key, stamp, value)

        return self.create_subscription(msg_type, topic, callback, qos, raw=True)

    def reject(self, reason: str, detail: str = "") -> None:
        """Count a rejected input; logged (throttled) and reported in diagnostics."""
        self.rejected[reason] += 1
        self.get_logger().warning(f"rejected {reason}: {detail}", throttle_duration_sec=1.0)

    def count_refusals(self, policy: Any) -> None:
        """Count the inputs an InputPolicy refused (stale stamps) as rejected."""
        if policy.refusals:
            for refusal in policy.take_refusals():
                self.reject(refusal.key, refusal.detail)

    def set_status(self, level: int, message: str) -> None:
        self._diag_level, self._diag_message = level, message

    def set_value(self, key: str, value: Any) -> None:
        self._diag_values[key] = str(value)

    def diagnostic_status(self) -> DiagnosticStatus:
        if self.diagnostic_values is not None:
            self.diagnostic_values()
        status = DiagnosticStatus(name=self.get_fully_qualified_name(), hardware_id="cdpr")
        level, message = self._diag_level, self._diag_message
        if self.rejected and level == DiagnosticStatus.OK:
            level, message = DiagnosticStatus.WARN, f"rejected {sum(self.rejected.values())} inputs"
        status.level, status.message = level, message
        values = {f"rejected.{k}": str(v) for k, v in sorted(self.rejected.items())}
        values.update({f"count.{k}": str(v) for k, v in sorted(self.counters.items())})
        values.update(self._diag_values)
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    def diagnostics_stamp_ns(self) -> int:
        """Stamp of /diagnostics messages: in lockstep the newest input stamp of the node's input
        policy (`policy`, sim time without /clock), else the node clock (sim time when use_sim_time)."""
        policy = getattr(self, "policy", None)
        if policy is not None and policy.lockstep:
            return int(policy.time_ns())
        return self.get_clock().now().nanoseconds

    def publish_diagnostics(self) -> None:
        from .messages import ns_to_stamp

        msg = DiagnosticArray()
        msg.header.stamp = ns_to_stamp(self.diagnostics_stamp_ns())
        msg.status = [self.diagnostic_status()]
        self._diag_pub.publish(msg)


def check_parameter_overrides(node: Node) -> None:
    """ConfigError naming the first parameter override (-p, params file) that the node did not
    declare, and the closest declared name: a typo must not silently run with the default."""
    import difflib

    declared = set(node._parameters)  # rclpy keeps declared parameters and overrides privately
    undeclared = sorted(
        k for k in node._parameter_overrides if k not in declared and not k.startswith("qos_overrides.")
    )
    if undeclared:
        close = difflib.get_close_matches(undeclared[0], sorted(declared), n=1, cutoff=0.6)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise ConfigError(
            f"parameter '{undeclared[0]}': not a parameter of node '{node.get_name()}'; {hint}"
            f"(declared: {', '.join(sorted(declared))})"
        )


def make_executor():
    """rclpy's EventsExecutor (experimental in Jazzy; several times less overhead per callback
    than the wait-set based executors) unless CDPR_EXECUTOR=single."""
    import os

    if os.environ.get("CDPR_EXECUTOR", "events") == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except ImportError:  # older rclpy
            pass
    return SingleThreadedExecutor()


ACK_TIMEOUT_S = 5.0  # > Fast DDS's default heartbeat period (3 s): a lost sample is repaired within it


def wait_for_acknowledgements(nodes: Sequence[Node], timeout_s: float = ACK_TIMEOUT_S) -> list[str]:
    """Wait until every reliable subscriber of every publisher of `nodes` has acknowledged all
    samples (at most timeout_s in all); the topics still unacknowledged. A node that ends its run
    (the plant) calls this before its writers go away: a sample lost on the way to a slow reader
    (e.g. a full shared-memory queue of the recorder) is re-sent only after a heartbeat, and
    would be lost for good if the process exited first."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    late = []
    for node in nodes:
        for publisher in node.publishers:
            if publisher.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            left = max(0.0, deadline - time.monotonic())
            if not publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                late.append(publisher.topic_name)
    return late


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """rclpy.init, build the node, spin until SIGINT/SIGTERM; exit status 2 on a config error."""
    return run_nodes([(None, factory)], args)


def _node_of_failed_constructor(exc: BaseException) -> Node | None:
    """The node whose constructor raised ``exc`` (the ``self`` of the outermost constructor frame
    in its traceback), None when no node object was made. Its rcl node and DDS participant exist
    from ``Node.__init__`` on; without an explicit destroy they would be left to the garbage
    collector, at an unknown time, possibly during interpreter finalisation."""
    tb = exc.__traceback__
    while tb is not None:
        candidate = tb.tb_frame.f_locals.get("self")
        if isinstance(candidate, Node):
            return candidate
        tb = tb.tb_next
    return None


CONFIG_ERROR_EXIT_S = 20.0  # s; the teardown after a config error takes well under 1 s when nothing stalls


def bound_config_error_exit(code: int, timeout_s: float | None = None) -> None:
    """Guarantee that a process stopped by a config error exits, with ``code``, within about
    ``timeout_s`` (s, default CONFIG_ERROR_EXIT_S) from now, whatever stalls in its teardown
    (destroying the half-built node, rclpy.shutdown, interpreter finalisation). Nothing has run
    and nothing is lost by exiting.

    If the deadline passes, a daemon thread prints every thread's Python stack to stderr (so the
    stall names its function) and calls ``os._exit(code)``; if that thread never gets the GIL
    (a stall inside C code that holds it, or late finalisation), faulthandler's C watchdog dumps
    the stacks 2 s later and exits with status 1.
    """

    timeout_s = CONFIG_ERROR_EXIT_S if timeout_s is None else timeout_s

    def expire() -> None:
        print(
            f"[ERROR] the exit after the config error did not finish in {timeout_s:g} s; every thread's stack:",
            file=sys.stderr,
            flush=True,
        )
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(code)

    timer = threading.Timer(timeout_s, expire)
    timer.daemon = True
    timer.start()
    faulthandler.dump_traceback_later(timeout_s + 2.0, exit=True, file=sys.stderr)


def run_nodes(factories: Sequence[tuple[str | None, Callable[[], Node]]], args: Sequence[str] | None = None) -> int:
    """Several nodes in one process on one executor (cdpr_common.container; one node: run_node).

    rclpy.init with ``args`` (global ROS arguments apply to every node), then each factory in
    order builds its node (a labelled one is named in errors: "node 'controller': ..."). A
    ConfigError, DescriptionError, ValueError or ParameterException in any constructor, or an
    undeclared parameter override, stops the process with exit status 2 after closing the nodes
    built so far (and destroying the one whose constructor raised), within
    CONFIG_ERROR_EXIT_S whatever stalls (bound_config_error_exit). Spins until SIGINT/SIGTERM or
    until a node sets ``finished`` (its ``exit_code`` is the process's); then every CdprNode
    publishes its final /diagnostics; after a finish, the process waits
    (wait_for_acknowledgements) until the reliable subscribers have every sample; then every
    node's ``close()`` runs, the last built first.

    Teardown order, explicit on every path (config error, signal, finish, exception): the
    executor (created only once every node is built) is shut down first, which unregisters its
    callbacks from the nodes' rcl entities; then each node is closed and destroyed (the last
    built first); then the context is shut down; the signal handlers are restored. Nothing of
    rclpy is left for the garbage collector or interpreter finalisation.
    """
    rclpy.init(
        args=args if args is not None else sys.argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO
    )
    executor: Any = None
    stop = {"requested": False}

    def _on_signal(signum, _frame):
        stop["requested"] = True
        if executor is not None and hasattr(executor, "wake"):
            executor.wake()

    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    nodes: list[Node] = []
    code = 0
    try:
        for label, factory in factories:
            try:
                node = factory()
                nodes.append(node)
                check_parameter_overrides(node)
            except (ConfigError, DescriptionError, ValueError, ParameterException) as exc:  # also a bad declared value
                prefix = f"node '{label}': " if label else ""
                print(f"[ERROR] {prefix}{exc}", file=sys.stderr, flush=True)
                bound_config_error_exit(EXIT_CONFIG_ERROR)
                failed = _node_of_failed_constructor(exc)
                if failed is not None and failed not in nodes:
                    # best effort: a node whose rclpy Node.__init__ itself raised may lack parts
                    with contextlib.suppress(Exception):
                        failed.destroy_node()
                return EXIT_CONFIG_ERROR
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        # The spin runs in the executor's own loop (no Python per event: spin_once per event cost
        # a context check and this loop's test each time); a node that finishes completes `done`,
        # which ends the spin at once. A signal's `stop` completes it from a 10 Hz steady timer (the
        # EventsExecutor returns on its timeout only when idle, and a lockstep chain never is).
        done = Future()

        def end_spin() -> None:
            if not done.done():
                done.set_result(True)

        def check_stop() -> None:
            if stop["requested"]:
                end_spin()

        for node in nodes:
            if isinstance(node, CdprNode):
                node.on_finish = end_spin
        if nodes:
            nodes[0].create_timer(0.1, check_stop, clock=Clock(clock_type=ClockType.STEADY_TIME))
        finished: list[Node] = []
        while rclpy.ok() and not stop["requested"] and not finished:
            executor.spin_until_future_complete(done, timeout_sec=0.1)
            finished = [n for n in nodes if getattr(n, "finished", False)]
        code = int(getattr(finished[0], "exit_code", 0)) if finished else 0
        reporters = [n for n in nodes if isinstance(n, CdprNode)]
        for node in reporters:
            node.publish_diagnostics()  # final report (counts of the whole run)
        if reporters:
            flush_until = time.monotonic() + 0.3
            while rclpy.ok() and time.monotonic() < flush_until:
                executor.spin_once(timeout_sec=0.05)
        late = wait_for_acknowledgements(nodes) if finished else []  # a run's end: everything delivered
        if late:
            print(f"[WARN] unacknowledged at exit after {ACK_TIMEOUT_S:.0f} s: {', '.join(late)}", file=sys.stderr)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()  # unregisters its callbacks from the nodes' entities
            executor = None  # the EventsExecutor is freed here, not at interpreter exit
        for node in reversed(nodes):
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code
