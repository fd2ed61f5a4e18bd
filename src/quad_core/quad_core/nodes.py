"""The ``main()`` every node of the suite shares."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node

from quad_core.config import ConfigError

#: Exit code for bad parameters or a bad scenario file.
BAD_INPUT = 2


def run(make_node: Callable[[], Node], name: str, args: list[str] | None = None) -> int:
    """Init, build and spin a node until Ctrl-C or SystemExit; its exit code.

    Bad parameters (out of range, or a bad scenario file) exit with 2 and a message naming them.
    """
    rclpy.init(args=args)
    node, code = None, 0
    try:
        node = make_node()
        rclpy.spin(node)
    except SystemExit as exc:
        code = int(exc.code or 0)
    except (ConfigError, InvalidParameterValueException) as exc:
        print(f'{name}: error: {exc}', file=sys.stderr)
        code = BAD_INPUT
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
