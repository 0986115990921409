"""ROS 2 launch file: the CDPR stack in realtime mode, the same nodes with the same params files
as `cdpr run SCENARIO --mode realtime` (both come from cdpr_bringup.orchestration.stack_spec).

    ros2 launch cdpr_bringup stack.launch.py scenario:=reference controller:=res_iss_clf_qp \
        management:=on out:=/tmp/cdpr_launch

Arguments: scenario (bundled name or YAML path), controller (res_iss_clf_qp | clf_qp | pid),
management (on | off), out (directory of params/ and bag/; must not hold a bag yet), compose
(none | control | control_plant | all, as `cdpr run --compose`: the composed nodes in one
`cdpr_common container` process).
Every node runs in namespace /cdpr (its default); the plant's end (scenario duration) ends the
launch.
"""

from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = {
    "scenario": "reference",
    "controller": "res_iss_clf_qp",
    "management": "on",
    "out": "/tmp/cdpr_launch",
    "compose": "none",
}


def _nodes(context, *_args, **_kwargs):
    from cdpr_bringup.orchestration.orchestrate import RunOptions
    from cdpr_bringup.orchestration.stack_spec import stack_processes

    value = {k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}
    out = Path(value["out"])
    options = RunOptions(
        scenario=value["scenario"],
        controller=value["controller"],
        management=value["management"] == "on",
        mode="realtime",
        out=out,
        compose=value["compose"],
    )
    actions = []
    for spec in stack_processes(options, out / "params"):
        if spec.arguments:  # the node container: no name (it would rename every node in it)
            node = Node(
                package=spec.package, executable=spec.executable, arguments=list(spec.arguments), output="screen"
            )
        else:
            node = Node(
                package=spec.package,
                executable=spec.executable,
                name=spec.name,
                parameters=[str(spec.nodes[0].params_file)],
                output="screen",
            )
        actions.append(node)
        if "plant" in [n.name for n in spec.nodes]:
            on_exit = OnProcessExit(target_action=node, on_exit=[EmitEvent(event=Shutdown())])
            actions.append(RegisterEventHandler(on_exit))
    return actions


def generate_launch_description():
    return LaunchDescription(
        [
            *(DeclareLaunchArgument(k, default_value=v) for k, v in ARGUMENTS.items()),
            OpaqueFunction(function=_nodes),
        ]
    )
