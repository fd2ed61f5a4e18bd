"""What every node of the suite shares: its ``main()`` (loading, readiness, signals, a clean
stop), its sensor QoS choice, and taking messages without the executor (the topics and their QoS
are the wire contract's, :mod:`quad_core.wire`).

A node's life, as its log tells it:

1. ``loading``: imports, parameters, and its numba kernels, loaded from the on-disk cache that
   ``./quad setup`` fills (compiling them on a cold cache takes minutes on a small machine, so
   a node still loading says so every few seconds);
2. ``loaded in X s (numba: N kernels compiled, M loaded from the cache)``;
3. ``ready``: each publisher named in its ``ready_subscribers`` parameter has matched that many
   subscriptions, and each node named in ``ready_nodes`` says it is ready. Until then the node
   says what it waits for, on ``~/ready`` (:data:`quad_core.wire.READY`) and in the log;
4. on SIGINT, SIGTERM or SIGHUP, or when the node ends itself (:meth:`SuiteNode.finish`):
   every reliable message it sent is acknowledged by its subscribers (the recorder) before it
   exits, and it logs ``sent: {topic: count}``; no traceback on a normal stop;
5. its own last work (:meth:`SuiteNode.close`: the recorder closes its bag), then the
   middleware teardown, in order and bounded by :data:`TEARDOWN_S`: the node's entities, rclpy's
   shutdown and the DDS participant. A teardown left to the garbage collector at interpreter
   exit has no bound and no stack to show; one that hangs here (Fast DDS and rclpy have known
   teardown hangs) dumps every thread's stack into the log and exits with
   :data:`TEARDOWN_HUNG`, instead of waiting to be killed.

A node is spun by rclpy's C++ events executor (several times cheaper per message than the
Python executors, which lockstep feels), unless it has a guard condition, which that executor
does not support (the bridge's UDP input).
"""

from __future__ import annotations

import faulthandler
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numba.core.event
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental.events_executor import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription

from quad_core import wire
from quad_core.config import ConfigError

#: Exit code for bad parameters or a bad scenario file.
BAD_INPUT = 2
#: Signals that stop a node as Ctrl-C does.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: How often a node still loading says so, and how often a running one looks for a stop.
LOADING_EVERY_S, STOP_POLL_S = 5.0, 0.1
#: How long a stopping node waits in all for its last reliable messages to be acknowledged.
ACK_TIMEOUT_S = 5.0
#: How long the middleware teardown may take once a node's work is done (destroying its
#: entities, shutting rclpy down, deleting the DDS participant), s. Past it the node's log gets
#: every thread's stack and the process exits with TEARDOWN_HUNG.
TEARDOWN_S = 5.0
#: Exit code of a node whose middleware teardown hung (faulthandler's, which exits from its own
#: C thread: a thread stuck in the middleware may hold the GIL).
TEARDOWN_HUNG = 1
#: How often a node that is not yet ready looks at its matched counts.
READY_POLL_S = 0.02
READY = 'ready'


class _Compiles(numba.core.event.Listener):
    """Counts numba compilations in this process (a kernel loaded from the cache is none)."""

    def __init__(self) -> None:
        self.count = 0

    def on_start(self, event: numba.core.event.Event) -> None:
        self.count += 1

    def on_end(self, event: numba.core.event.Event) -> None:
        pass


COMPILES = _Compiles()
numba.core.event.register('numba:compile', COMPILES)


def cache_hits() -> int:
    """Kernels loaded from numba's cache, over every dispatcher of the loaded quad_* modules."""
    dispatchers = {id(obj): obj for name, module in list(sys.modules.items())
                   if name.startswith('quad_') for obj in vars(module).values()
                   if isinstance(obj, numba.core.dispatcher.Dispatcher)}
    return sum(sum(d.stats.cache_hits.values()) for d in dispatchers.values())


def jit_summary() -> str:
    """``numba: N kernels compiled, M loaded from the cache``, for this process so far."""
    return f'numba: {COMPILES.count} kernels compiled, {cache_hits()} loaded from the cache'


class CountingPublisher(Publisher):
    """A publisher that counts what it sends (logged at exit, to check a bag against)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.sent = 0

    def publish(self, msg: Any) -> None:
        super().publish(msg)
        self.sent += 1


class SuiteNode(Node):
    """A node of the suite: its publishers count what they send."""

    #: Set by :func:`run` once the node is loaded.
    readiness: Readiness
    #: Set by :meth:`finish`: the node's spin ends with this exit code.
    exit_code: int | None = None

    def close(self) -> object:
        """The node's own last work, after its last messages are acknowledged and before the
        middleware is torn down (outside that bound: closing a large bag may take a while)."""
        return None

    def finish(self, code: int) -> None:
        """End the node's run with ``code`` once the callback returns (raising SystemExit from
        a callback makes the events executor log it as a fatal error)."""
        self.exit_code = code

    def create_publisher(self, *args: Any, **kwargs: Any) -> Publisher:
        kwargs.setdefault('publisher_class', CountingPublisher)
        return super().create_publisher(*args, **kwargs)

    def sensor_qos(self) -> QoSProfile:
        """The QoS of the sensor topics (IMU, mocap poses), from the ``sensor_qos`` parameter:
        ``sensor_data`` (SensorDataQoS, the default) or ``reliable`` (lockstep)."""
        value = self.declare_parameter('sensor_qos', 'sensor_data', ParameterDescriptor(
            description=f'sensor_qos (one of {", ".join(wire.SENSOR_QOS)})', read_only=True)).value
        if value not in wire.SENSOR_QOS:
            raise ConfigError(f'sensor_qos: must be one of {", ".join(wire.SENSOR_QOS)}, '
                              f'got {value!r}')
        return wire.SENSOR_QOS[value]


def _string_array(node: Node, name: str, text: str) -> list[str]:
    return list(node.declare_parameter(name, Parameter.Type.STRING_ARRAY, ParameterDescriptor(
        description=text, read_only=True)).value or [])


class Readiness:
    """Whether a node is ready to fly: its listed publishers matched, its listed peers ready."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self._wanted = self._subscribers(node)
        self._peers: dict[str, str | None] = {}
        for peer in _string_array(node, 'ready_nodes', 'ready once these nodes say they are'):
            self._peers[peer] = None
            wire.subscribe(node, wire.READY, self._on_peer(peer), name=wire.ready_topic(peer))
        self.status = ''
        self._pub = wire.advertise(node, wire.READY, name='~/ready', publisher_class=Publisher)
        self._timer = node.create_timer(READY_POLL_S, self._check,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._check()

    @staticmethod
    def _subscribers(node: Node) -> dict[str, tuple[Publisher, int]]:
        """The ``ready_subscribers`` entries ('TOPIC=N'), each with the node's publisher."""
        pubs = {p.topic_name: p for p in node.publishers}
        wanted = {}
        for entry in _string_array(node, 'ready_subscribers',
                                   "ready once each TOPIC=N publisher has matched N subscribers"):
            topic, _, count = entry.rpartition('=')
            topic = node.resolve_topic_name(topic) if topic else topic
            if topic not in pubs or not count.isdigit():
                raise ConfigError(f'ready_subscribers: {entry!r} is not TOPIC=N with one of '
                                  f'this node\'s topics ({", ".join(sorted(pubs))})')
            wanted[topic] = (pubs[topic], int(count))
        return wanted

    def _on_peer(self, peer: str) -> Callable[[Any], None]:
        topic = wire.READY.renamed(wire.ready_topic(peer))

        def update(msg: Any) -> None:
            self._peers[peer] = wire.decode_text(msg, topic)
        return update

    @property
    def ready(self) -> bool:
        return self.status == READY

    def waiting_for(self) -> list[str]:
        """What the node still waits for, in words."""
        missing = [f'{topic} ({pub.get_subscription_count()} of {n} subscribers matched)'
                   for topic, (pub, n) in self._wanted.items()
                   if pub.get_subscription_count() < n]
        return missing + [f'{peer} ({state or "not heard from"})'
                          for peer, state in self._peers.items() if state != READY]

    def _check(self) -> None:
        missing = self.waiting_for()
        status = 'waiting for ' + ', '.join(missing) if missing else READY
        if status == self.status:
            return
        self.status = status
        self._pub.publish(wire.encode_text(status))
        self.node.get_logger().info(status)
        if not missing:
            self._timer.cancel()


class _StopSignals:
    """SIGINT, SIGTERM and SIGHUP ask for a stop; while loading, they interrupt it."""

    def __enter__(self) -> _StopSignals:
        self.requested = False
        self.loading = True
        self._previous = {sig: signal.signal(sig, self._handle) for sig in STOP_SIGNALS}
        return self

    def _handle(self, signum: int, frame: object) -> None:
        self.requested = True
        if self.loading:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class _Loading:
    """Says every LOADING_EVERY_S that the node is still loading (the main thread is busy)."""

    def __init__(self, name: str) -> None:
        self.logger, self.start = rclpy.logging.get_logger(name), time.monotonic()
        self._done = threading.Event()

    def __enter__(self) -> _Loading:
        self.logger.info('loading: parameters, scenario and numba kernels (from the cache that '
                         './quad setup fills; compiling them on a cold cache takes minutes)')
        threading.Thread(target=self._remind, daemon=True).start()
        return self

    def _remind(self) -> None:
        while not self._done.wait(LOADING_EVERY_S):
            self.logger.info(f'still loading after {time.monotonic() - self.start:.0f} s '
                             f'({jit_summary()} so far)')

    def __exit__(self, *exc: object) -> None:
        self._done.set()


def run(make_node: Callable[[], Node], name: str, args: list[str] | None = None) -> int:
    """Init, build and spin a node until a stop signal or SystemExit; its exit code.

    Bad parameters (out of range, or a bad scenario file) exit with 2 and a message naming them.
    """
    with _StopSignals() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node, code = None, 0
        try:
            with _Loading(name) as loading:
                node = make_node()
            stop.loading = False
            node.get_logger().info(f'loaded in {time.monotonic() - loading.start:.1f} s '
                                   f'({jit_summary()})')
            node.readiness = Readiness(node)
            code = _spin(node, stop)
        except SystemExit as exc:
            code = int(exc.code or 0)
        except (ConfigError, ParameterException, NameValidationException) as exc:
            print(f'{name}: error: {exc}', file=sys.stderr, flush=True)
            code = BAD_INPUT
        except KeyboardInterrupt:
            pass
        finally:
            if node is not None:
                _finish(node)
                if isinstance(node, SuiteNode):
                    node.close()
            _teardown(node)
    return code


def _teardown(node: Node | None) -> None:
    """Destroy the node, shut rclpy down and delete the DDS participant, within TEARDOWN_S."""
    context = rclpy.get_default_context() if node is None else node.context
    faulthandler.dump_traceback_later(TEARDOWN_S, exit=True)
    try:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()
        rclpy.try_shutdown()  # a fresh default context, should this process init rclpy again
        context.destroy()
    finally:  # a teardown that raises is no hang: its exception is what the process ends with
        faulthandler.cancel_dump_traceback_later()


def _spin(node: Node, stop: _StopSignals) -> int:
    """Until a stop signal, the node's :meth:`~SuiteNode.finish` or the context shut down from
    elsewhere (a normal stop too: no ExternalShutdownException traceback); the exit code."""
    guarded = next(iter(node.guards), None) is not None
    executor = rclpy.executors.SingleThreadedExecutor() if guarded else EventsExecutor()
    executor.add_node(node)
    try:
        while not stop.requested and rclpy.ok() and getattr(node, 'exit_code', None) is None:
            executor.spin_once(timeout_sec=STOP_POLL_S)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
    return getattr(node, 'exit_code', None) or 0


def _finish(node: Node) -> None:
    """Wait (bounded) until the subscribers acknowledged every reliable message; log the counts."""
    deadline = time.monotonic() + ACK_TIMEOUT_S
    late = [p.topic_name for p in node.publishers if node.context.ok() and not
            p.wait_for_all_acked(Duration(nanoseconds=max(int((deadline - time.monotonic())
                                                               * 1e9), 0)))]
    if late:
        node.get_logger().warning(f'not acknowledged within {ACK_TIMEOUT_S:g} s: '
                                  f'{", ".join(late)}')
    sent = {p.topic_name: p.sent for p in node.publishers if isinstance(p, CountingPublisher)}
    node.get_logger().info(f'sent: {json.dumps(sent, sort_keys=True)}; {jit_summary()}')


def take_all(sub: Subscription) -> Iterator[tuple[Any, dict[str, Any]]]:
    """(message, message info) of every message already delivered to ``sub``, taken without
    the executor: a batch at once, or in an order the executor would not keep."""
    with sub.handle:
        while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
            yield taken
