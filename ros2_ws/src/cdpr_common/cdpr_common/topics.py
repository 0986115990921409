"""The topic contract in one place (docs/design.md §3): names, message types, message constants.

Pure Python (no rclpy), so cores, nodes, the recorder, the metrics and the tools all read the
same names. Nodes are created in NAMESPACE and use the relative names (remappable with
--ros-args -r); tools reading a bag use `absolute(name)`. The integer constants equal those of
the cdpr_msgs definitions (ros2_ws/src/cdpr_msgs/msg/*.msg); tests/test_msgs_* check that.
"""

from __future__ import annotations

from cdpr_model.timebase import NS_PER_S  # noqa: F401 (re-exported: the one time unit)

NAMESPACE = "/cdpr"
WORLD_FRAME = "world"

# ---- relative topic names (in NAMESPACE) -------------------------------------------------------
STATE = "state"  # cdpr_msgs/PlatformState, plant rate
CABLE_STATES = "cable_states"  # sensor_msgs/JointState, plant rate
COLLISION = "collision"  # cdpr_msgs/CollisionEvent, plant rate
TENSION_BOUNDS = "tension_bounds"  # cdpr_msgs/TensionBounds, plant rate
REFERENCE = "reference"  # cdpr_msgs/PlatformReference, control rate
WRENCH_CMD = "wrench_cmd"  # geometry_msgs/WrenchStamped, control rate
CONTROLLER_STATUS = "controller_status"  # cdpr_msgs/ControllerStatus, control rate
TENSION_CMD = "tension_cmd"  # cdpr_msgs/CableTensions, control rate
SIM_WRAP = "sim/wrap"  # cdpr_msgs/WrapState (simulation ground truth)
SIM_EXTERNAL_WRENCH = "sim/external_wrench"  # geometry_msgs/WrenchStamped (ground truth)
SIM_STATE = "sim/state"  # cdpr_msgs/PlatformState, the plant's truth when the pose is estimated
TRACKER_POSE = "tracker/pose"  # geometry_msgs/PoseStamped, motion-capture pose (own rate, latency)
STATE_ESTIMATE = "state_estimate"  # cdpr_msgs/StateEstimate, FK residual and fit quality
POSE = "pose"  # geometry_msgs/PoseStamped, the platform pose for RViz/Foxglove
MARKERS = "markers"  # visualization_msgs/MarkerArray
EMERGENCY_STOP = "emergency_stop"  # std_msgs/Bool topic and std_srvs/SetBool service
CLOCK = "/clock"  # rosgraph_msgs/Clock (lockstep sim time)
DIAGNOSTICS = "/diagnostics"  # diagnostic_msgs/DiagnosticArray

# Recorded topics -> message type (None: recorded with whatever type the publisher offers; the
# Foxglove bridge creates the channel of every topic with a type here before its server listens).
MESSAGE_TYPES: dict[str, str | None] = {
    STATE: "cdpr_msgs/msg/PlatformState",
    POSE: "geometry_msgs/msg/PoseStamped",
    CABLE_STATES: "sensor_msgs/msg/JointState",
    REFERENCE: "cdpr_msgs/msg/PlatformReference",
    WRENCH_CMD: "geometry_msgs/msg/WrenchStamped",
    CONTROLLER_STATUS: "cdpr_msgs/msg/ControllerStatus",
    TENSION_BOUNDS: "cdpr_msgs/msg/TensionBounds",
    COLLISION: "cdpr_msgs/msg/CollisionEvent",
    TENSION_CMD: "cdpr_msgs/msg/CableTensions",
    SIM_WRAP: "cdpr_msgs/msg/WrapState",
    SIM_EXTERNAL_WRENCH: "geometry_msgs/msg/WrenchStamped",
    MARKERS: "visualization_msgs/msg/MarkerArray",
    SIM_STATE: None,  # sensing realistic*: runtime type (absent in ideal runs)
    TRACKER_POSE: None,
    STATE_ESTIMATE: None,
    CLOCK: "rosgraph_msgs/msg/Clock",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}

# Topics of a fixed type that a recorder subscribes only once they have publishers, with a QoS
# compatible with theirs (cdpr_bringup.tools.topic_tools.adapted_qos), as when their type was left
# to run time: /diagnostics is published reliable and volatile (depth 10, cdpr_common.node), which a
# lockstep (transient-local) subscription made at start-up would never match; markers keep the
# timing and QoS they were recorded with.
SUBSCRIBED_WHEN_PUBLISHED: frozenset[str] = frozenset({MARKERS, DIAGNOSTICS})


def absolute(name: str, namespace: str = NAMESPACE) -> str:
    """Fully qualified topic name: '/cdpr/state' for 'state'; absolute names are kept."""
    return name if name.startswith("/") else f"{namespace.rstrip('/')}/{name}"


# ---- message constants (equal to cdpr_msgs) -----------------------------------------------------
# CollisionEvent.kind
KIND_NONE, KIND_CABLE, KIND_PLATFORM, KIND_PAYLOAD = 0, 1, 2, 3
KIND_NAMES = {KIND_NONE: "none", KIND_CABLE: "cable", KIND_PLATFORM: "platform", KIND_PAYLOAD: "payload"}
# TensionBounds.phase
NOMINAL, REDUCING, REDUCED, RESTORING = 0, 1, 2, 3
PHASE_NAMES = {NOMINAL: "nominal", REDUCING: "reducing", REDUCED: "reduced", RESTORING: "restoring"}
# ControllerStatus.qp_status
QP_SOLVED, QP_MAX_ITER, QP_INFEASIBLE, QP_NOT_RUN, QP_STALE_INPUT = 0, 1, 2, 3, 4
