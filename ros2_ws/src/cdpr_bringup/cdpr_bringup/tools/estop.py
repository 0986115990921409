"""``cdpr estop on|off``: engage or deliberately release the plant's emergency stop.

``on`` calls the plant's ``emergency_stop`` service (std_srvs/SetBool, true): anyone may engage.
``off`` sets the plant's parameter ``emergency_stop_release`` to the operator token (from
``--token-file``, else $CDPR_OPERATOR_TOKEN) through its set_parameters service; the plant
compares it in constant time, releases ESTOP -> SAFE_HOLD (held until the next valid command)
and never stores the value. A ``false`` on the emergency_stop topic or service never releases.
Exit status: 0 done, 1 refused or no plant, 2 usage (no token).
"""

from __future__ import annotations

import argparse
import os
import sys


def _token(path: str | None) -> str:
    if path:
        with open(path) as handle:
            return handle.read().strip()
    return os.environ.get("CDPR_OPERATOR_TOKEN", "").strip()


def estop(
    action: str, namespace: str = "/cdpr", node: str = "plant", token: str = "", timeout: float = 10.0
) -> tuple[bool, str]:
    """(ok, message) of one engage ('on') or release ('off') request."""
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import SetBool

    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    peer = rclpy.create_node("cdpr_estop_cli", context=context, start_parameter_services=False)
    try:
        base = f"{namespace.rstrip('/')}"
        if action == "on":
            client, request = peer.create_client(SetBool, f"{base}/emergency_stop"), SetBool.Request(data=True)
        else:
            client = peer.create_client(SetParameters, f"{base}/{node}/set_parameters")
            value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=token)
            request = SetParameters.Request(parameters=[Parameter(name="emergency_stop_release", value=value)])
        if not client.wait_for_service(timeout_sec=timeout):
            return False, f"no plant service {client.srv_name} within {timeout:g} s"
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=context)
        executor.add_node(peer)
        future = client.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            return False, f"{client.srv_name}: no answer within {timeout:g} s"
        result = future.result()
        if action == "on":
            return bool(result.success), result.message
        reason = result.results[0].reason
        return reason.startswith(("released", "not engaged")), reason
    finally:
        peer.destroy_node()
        rclpy.shutdown(context=context)


def _cmd_estop(args: argparse.Namespace) -> int:
    token = ""
    if args.action == "off":
        try:
            token = _token(args.token_file)
        except OSError as exc:
            print(f"cdpr estop: --token-file {args.token_file}: {exc.strerror}", file=sys.stderr)
            return 2
        if not token:
            print("cdpr estop off: no operator token: give --token-file or set CDPR_OPERATOR_TOKEN", file=sys.stderr)
            return 2
    ok, message = estop(args.action, args.namespace, args.node, token, args.timeout)
    print(f"cdpr estop {args.action}: {message}", file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


def add_estop_parser(sub) -> None:
    parser = sub.add_parser(
        "estop", help="engage (on) or release (off, needs the operator token) the plant's emergency stop"
    )
    parser.add_argument("action", choices=["on", "off"])
    parser.add_argument("--namespace", default="/cdpr", help="namespace of the plant (default /cdpr)")
    parser.add_argument("--node", default="plant", help="plant node name (default plant)")
    parser.add_argument(
        "--token-file", default=None, help="file with the operator token (default $CDPR_OPERATOR_TOKEN)"
    )
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the plant")
    parser.set_defaults(func=_cmd_estop)
