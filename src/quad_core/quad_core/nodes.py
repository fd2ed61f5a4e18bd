"""The ``main()`` every node of the suite shares, and taking messages without the executor."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from typing import Any

import rclpy
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.subscription import Subscription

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


def take_all(sub: Subscription) -> Iterator[tuple[Any, dict[str, Any]]]:
    """(message, message info) of every message already delivered to ``sub``, taken without
    the executor: a batch at once, or in an order the executor would not keep."""
    with sub.handle:
        while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
            yield taken
