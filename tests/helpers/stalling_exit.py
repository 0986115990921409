"""A node whose constructor raises ConfigError and whose exit then stalls (an atexit handler
that busy-loops, as a stall in interpreter finalisation would): run_node must still exit with
status 2, within cdpr_common.node.CONFIG_ERROR_EXIT_S (set to 2 s here), after printing the
stall's stack. Used by tests/test_bad_params.py.

    python tests/helpers/stalling_exit.py
"""

from __future__ import annotations

import atexit
import sys

from rclpy.node import Node

from cdpr_common import node as cdpr_node


def spin_forever() -> None:
    while True:
        pass


class StallingNode(Node):
    def __init__(self) -> None:
        super().__init__("stalling_exit")
        atexit.register(spin_forever)
        raise cdpr_node.ConfigError("parameter 'robot_description': deliberately invalid; give a valid file")


if __name__ == "__main__":
    cdpr_node.CONFIG_ERROR_EXIT_S = 2.0
    sys.exit(cdpr_node.run_node(StallingNode))
