"""MoveTo action server of the realtime controller (action ``move_to`` in its namespace).

Thin glue around cdpr_control.goals: a goal is validated against the latest tension bounds
(rejected with the reason, visible to the client as a rejected goal and in the log and
/diagnostics), then the controller's reference becomes a minimum-jerk PoseSegment from the
reference it holds now; feedback (progress, position and orientation error) at the control
rate; a new goal preempts the running one (result reached = false, "preempted"); a cancel holds
the reference where it is at that tick. The result's final_error is the position error of the
tick that reached the target.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.task import Future

from cdpr_msgs.action import MoveTo

from .goals import GoalRejected, PoseSegment, validate_move_goal


def goal_target(goal: Any) -> np.ndarray:
    """MoveTo.Goal -> target y_d (6,) [m, rad]."""
    p, e = goal.position, goal.euler_zyx
    return np.array([p.x, p.y, p.z, e.x, e.y, e.z], dtype=float)


class MoveToServer:
    """Serves ``move_to`` for a realtime ControllerNode (needs its trajectory, reference_time,
    bounds and robot); call :meth:`on_tick` after every control tick."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.active: Any = None  # goal handle being executed
        self.done: Future | None = None
        self.outcome: tuple[str, bool, float, str] | None = None
        self._server = ActionServer(
            node,
            MoveTo,
            "move_to",
            execute_callback=self.execute,
            goal_callback=self.on_goal,
            cancel_callback=lambda _h: CancelResponse.ACCEPT,
            handle_accepted_callback=self.on_accepted,
        )

    def reference_now(self) -> tuple[float, np.ndarray]:
        """(reference time [s], y_d (6,)) the controller holds now."""
        t = max(0.0, float(self.node.reference_time))
        return t, self.node.trajectory.sample(t)[0]

    def on_goal(self, goal: Any) -> GoalResponse:
        node = self.node
        latest_bounds = node.policy.latest("tension_bounds")
        if node.first_state_ns is None or latest_bounds is None:
            node.get_logger().warning("MoveTo rejected: the controller has not started (no state or bounds yet)")
            node.counters["goals_rejected"] += 1
            return GoalResponse.REJECT
        _stamp, (lower, upper) = latest_bounds
        _t, start = self.reference_now()
        try:
            validate_move_goal(node.robot, start, goal_target(goal), float(goal.duration), lower, upper)
        except GoalRejected as exc:
            node.get_logger().warning(f"MoveTo rejected: {exc}")
            node.set_value("goal.last_rejection", str(exc))
            node.counters["goals_rejected"] += 1
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def on_accepted(self, handle: Any) -> None:
        if self.active is not None:
            self._finish("abort", False, "preempted by a new goal")
        t, start = self.reference_now()
        goal = handle.request
        self.node.trajectory = PoseSegment(start, goal_target(goal), t, float(goal.duration))
        self.active = handle
        self.done = Future()
        self.node.counters["goals_accepted"] += 1
        handle.execute()

    async def execute(self, handle: Any) -> Any:
        done = self.done
        outcome = await done if done is not None else ("abort", False, float("nan"), "no segment")
        kind, reached, error, message = outcome
        getattr(handle, {"succeed": "succeed", "cancel": "canceled", "abort": "abort"}[kind])()
        return MoveTo.Result(reached=reached, final_error=error, message=message)

    def _finish(self, kind: str, reached: bool, message: str, error: float | None = None) -> None:
        error = float(self.node.last_position_error) if error is None else error
        if self.done is not None and not self.done.done():
            self.done.set_result((kind, reached, error, message))
        self.active, self.done = None, None

    def on_tick(self, position_error: float, orientation_error: float) -> None:
        """After a realtime tick: feedback, cancel, completion."""
        handle = self.active
        if handle is None:
            return
        segment = self.node.trajectory
        t = max(0.0, float(self.node.reference_time))
        if handle.is_cancel_requested:
            self.node.trajectory = PoseSegment.hold(segment.sample(t)[0], t)
            self._finish("cancel", False, f"cancelled at {100 * segment.progress(t):.0f} %", position_error)
            return
        handle.publish_feedback(
            MoveTo.Feedback(
                progress=segment.progress(t), position_error=position_error, orientation_error=orientation_error
            )
        )
        if t >= segment.end_time:
            self._finish("succeed", True, "target reached", position_error)
