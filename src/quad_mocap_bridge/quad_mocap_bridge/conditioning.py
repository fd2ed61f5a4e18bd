"""Mocap pose conditioning: reject bad samples, gate outliers, tell when the stream is stale.

Pure (no ROS), so every input source shares it: PoseStamped now, VICON UDP, CSV replay and
MAVLink later. A source hands each sample to :meth:`PoseConditioner.condition` with its capture
stamp (or ``None`` when it has none: then ``received − latency_s`` is used) and the time it was
received, on the clock that :meth:`PoseConditioner.stale` is later asked with.

Checks, in order, each rejection counted: non-finite values; a quaternion whose norm is off 1 by
more than :data:`QUATERNION_TOLERANCE` (closer ones are renormalised); a stamp not after the last
accepted one; a jump from the last accepted pose faster than ``max_speed_m_s``. The speed gate
heals by itself: a real jump is accepted once enough stamp time has passed to make it plausible.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from quad_core.config import spec

#: Largest accepted | |q| − 1 |; closer quaternions are renormalised.
QUATERNION_TOLERANCE = 1e-3
#: Counters that are rejections (a pose that was received but not published).
REJECTIONS = ('non_finite', 'bad_quaternion', 'out_of_order', 'outliers')


@dataclass(frozen=True)
class ConditionerConfig:
    """Outlier gate, staleness and latency settings."""

    #: A jump implying a speed above this vs the last accepted pose is an outlier.
    max_speed_m_s: float = spec(20.0, low=0.01, high=1000.0, unit='m/s')
    #: No accepted pose for longer than this: the stream is stale.
    stale_timeout_s: float = spec(0.1, low=0.001, high=60.0, unit='s')
    #: Subtracted from the receive time for sources with no capture stamp.
    latency_s: float = spec(0.0, low=0.0, high=1.0, unit='s')


@dataclass
class Counters:
    """What happened to the received poses (and how often the stream went stale)."""

    received: int = 0
    published: int = 0
    non_finite: int = 0
    bad_quaternion: int = 0
    out_of_order: int = 0
    outliers: int = 0
    stale_events: int = 0
    #: Samples the source lost (empty file cells, an object missing from a frame or repeating
    #: its last pose): never received, so not rejections.
    occluded: int = 0

    def rejected(self) -> int:
        """Poses received and not published."""
        return sum(getattr(self, name) for name in REJECTIONS)

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Pose:
    """An accepted pose: capture stamp (s), position (3,) m, unit quaternion (w, x, y, z)."""

    stamp: float
    position: np.ndarray
    quaternion: np.ndarray


def stale_warning(body: str, age_s: float | None) -> str:
    """The stale warning, worded as motion_capture_tracking words it."""
    if age_s is None:
        return f'No pose received for {body} yet.'
    return f'No updated pose for {body} for {age_s:f} s.'


@dataclass
class PoseConditioner:
    """Validates a stream of poses of one body and keeps its counters."""

    config: ConditionerConfig = field(default_factory=ConditionerConfig)
    counters: Counters = field(default_factory=Counters)
    #: The last accepted pose and when it was received.
    last: Pose | None = None
    last_received: float | None = None
    #: Why the last rejected pose was rejected (a counter name), None if none yet.
    last_rejection: str | None = None
    _stale_counted: bool = False

    def condition(self, stamp: float | None, position: np.ndarray, quaternion: np.ndarray,
                  received: float) -> Pose | None:
        """The conditioned pose, or None (counted) when the sample is rejected."""
        self.counters.received += 1
        if stamp is None:
            stamp = received - self.config.latency_s
        position = np.asarray(position, dtype=float)
        quaternion = np.asarray(quaternion, dtype=float)
        reason = self._check(stamp, position, quaternion)
        if reason is not None:
            setattr(self.counters, reason, getattr(self.counters, reason) + 1)
            self.last_rejection = reason
            return None
        self._note_gap(received)
        pose = Pose(float(stamp), position.copy(), quaternion / np.linalg.norm(quaternion))
        self.last, self.last_received = pose, received
        self.counters.published += 1
        return pose

    def _check(self, stamp: float, position: np.ndarray, quaternion: np.ndarray) -> str | None:
        """The name of the failed check's counter, or None when the sample is good."""
        if not (math.isfinite(stamp) and np.all(np.isfinite(position))
                and np.all(np.isfinite(quaternion))):
            return 'non_finite'
        if abs(np.linalg.norm(quaternion) - 1.0) > QUATERNION_TOLERANCE:
            return 'bad_quaternion'
        if self.last is None:
            return None
        dt = stamp - self.last.stamp
        if dt <= 0.0:
            return 'out_of_order'
        if np.linalg.norm(position - self.last.position) > self.config.max_speed_m_s * dt:
            return 'outliers'
        return None

    def _note_gap(self, received: float) -> None:
        """Count a stale episode that ended before anyone asked :meth:`stale`."""
        if self.last_received is not None and not self._stale_counted and (
                received - self.last_received > self.config.stale_timeout_s):
            self.counters.stale_events += 1
        self._stale_counted = False

    def age(self, now: float) -> float | None:
        """Seconds since the last accepted pose was received; None before the first."""
        return None if self.last_received is None else now - self.last_received

    def stale(self, now: float) -> bool:
        """Whether no pose has been accepted for ``stale_timeout_s`` (or ever)."""
        age = self.age(now)
        if age is None:
            return True
        if age <= self.config.stale_timeout_s:
            return False
        if not self._stale_counted:
            self.counters.stale_events += 1
            self._stale_counted = True
        return True

    def reset(self) -> None:
        """Forget the last pose (e.g. the clock jumped back); the counters are kept."""
        self.last = self.last_received = None
        self._stale_counted = False


def assess(counters: Counters, previous: Counters, stale: bool, age_s: float | None,
           body: str) -> tuple[bool, str]:
    """(healthy, summary) for a diagnostics period that started at ``previous``."""
    rejected = counters.rejected() - previous.rejected()
    occluded = counters.occluded - previous.occluded
    problems = []
    if stale:
        problems.append(stale_warning(body, age_s))
    if occluded:
        problems.append(f'{occluded} samples occluded in the last period')
    if rejected:
        kinds = ', '.join(f'{name} {getattr(counters, name) - getattr(previous, name)}'
                          for name in REJECTIONS
                          if getattr(counters, name) != getattr(previous, name))
        problems.append(f'{rejected} poses rejected in the last period ({kinds})')
    return not problems, ' '.join(problems) or 'OK'
