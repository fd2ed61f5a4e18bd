"""Mocap pose conditioning: reject bad samples, gate outliers, tell when the stream is stale.

Pure (no ROS), so every input source shares it: PoseStamped, VICON UDP, file replay and
MAVLink. A source hands each sample to :meth:`PoseConditioner.condition` with its capture
stamp (or ``None`` when it has none: then ``received − latency_s`` is used) and the time it was
received, on the clock that :meth:`PoseConditioner.stale` is later asked with. Where that clock
is simulation time, which a node learns from /clock messages and so lags the simulator, the
source also gives the arrival on the monotonic clock (``arrived``: time as it passes, whatever
the system clock is set to).

Checks, in order, each rejection counted by its reason: non-finite values; a quaternion whose
norm is off 1 by more than :data:`QUATERNION_TOLERANCE` (closer ones are renormalised); a
coordinate beyond ``max_position_m``; a stamp more than ``max_future_s`` after the receive
time (with ``arrived``: more than ``max_future_s`` further ahead of the last accepted stamp than
the wall-clock time between their arrivals); a stamp not after the last accepted one; a jump
from the last accepted pose faster than ``max_speed_m_s`` (over at least ``min_interval_s``, so
that stamps bunched by a stalled sender or network do not make real poses outliers).

A track never locks out. The first plausible pose starts it at once (the simulator's lockstep
waits on it). A pose refused only for its order or its speed is kept as a candidate: when
``reacquire_poses`` of them in a row agree with each other (in order, at a plausible speed), the
track moves to them, counted as ``reacquired``. So after a bad first pose, a pose stamped
ahead, a burst of lies or a gap after which the body is elsewhere, the genuine stream is
published again by its ``reacquire_poses``-th sample, without waiting for the speed gate to
open.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from quad_core.config import spec

#: Largest accepted | |q| − 1 |; closer quaternions are renormalised.
QUATERNION_TOLERANCE = 1e-3
#: Counters that are rejections (a pose that was received but not published).
REJECTIONS = ('non_finite', 'bad_quaternion', 'out_of_range', 'future', 'out_of_order',
              'outliers')


@dataclass(frozen=True)
class ConditionerConfig:
    """Outlier gate, staleness, latency, plausibility and reacquisition settings."""

    #: A jump implying a speed above this vs the last accepted pose is an outlier.
    max_speed_m_s: float = spec(20.0, low=0.01, high=1000.0, unit='m/s')
    #: No accepted pose for longer than this: the stream is stale.
    stale_timeout_s: float = spec(0.1, low=0.001, high=60.0, unit='s')
    #: Subtracted from the receive time for sources with no capture stamp.
    latency_s: float = spec(0.0, low=0.0, high=1.0, unit='s')
    #: A stamp later than the receive time by more than this is refused (``future``); on
    #: simulation time, one that runs further ahead of the last accepted stamp than the wall
    #: clock between their arrivals, by more than this.
    max_future_s: float = spec(0.05, low=0.0, high=10.0, unit='s')
    #: A coordinate farther than this from the origin is refused (``out_of_range``).
    max_position_m: float = spec(1000.0, low=0.1, high=1e7, unit='m')
    #: Poses in a row, refused for order or speed but agreeing with each other, that move the
    #: track to them (and, for the UDP stream, frames that re-anchor its numbering).
    reacquire_poses: int = spec(3, low=2, high=100)
    #: The speed gate takes poses stamped closer than this as this far apart: receive stamps
    #: bunch up when the sender or the network stalls (without it, a 200 Hz, 4 m/s stream
    #: beside two busy loops lost 3 of 800 real frames as outliers), and a real pose must not
    #: become an outlier for it. A jump beyond max_speed_m_s × this is still one.
    min_interval_s: float = spec(0.005, low=0.0, high=1.0, unit='s')


@dataclass
class Counters:
    """What happened to the received poses (and how often the stream went stale)."""

    received: int = 0
    published: int = 0
    non_finite: int = 0
    bad_quaternion: int = 0
    out_of_range: int = 0
    future: int = 0
    out_of_order: int = 0
    outliers: int = 0
    #: Times the track moved to ``reacquire_poses`` refused poses that agreed.
    reacquired: int = 0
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


class Pose(NamedTuple):
    """An accepted pose: capture stamp (s), position m and unit quaternion (w, x, y, z), as
    plain floats (``xyz``, ``wxyz``) and as arrays (``position``, ``quaternion``)."""

    stamp: float
    xyz: tuple[float, float, float]
    wxyz: tuple[float, float, float, float]

    @property
    def position(self) -> np.ndarray:
        return np.array(self.xyz)

    @property
    def quaternion(self) -> np.ndarray:
        return np.array(self.wxyz)


def stale_warning(body: str, age_s: float | None) -> str:
    """The stale warning, worded as motion_capture_tracking words it."""
    if age_s is None:
        return f'No pose received for {body} yet.'
    return f'No updated pose for {body} for {age_s:f} s.'


@dataclass
class PoseConditioner:
    """Validates a stream of poses of one body and keeps its counters.

    Plain floats inside: a pose costs microseconds, not numpy's per-call overhead.
    """

    config: ConditionerConfig = field(default_factory=ConditionerConfig)
    counters: Counters = field(default_factory=Counters)
    #: The last accepted pose and when it was received.
    last: Pose | None = None
    last_received: float | None = None
    #: Why the last rejected pose was rejected (a counter name), None if none yet.
    last_rejection: str | None = None
    _stale_counted: bool = False
    #: (stamp, position, wall-clock arrival or None) of the track: the last accepted pose's.
    _track: tuple[float, tuple[float, float, float], float | None] | None = None
    #: (stamp, position, how many in a row) of the refused poses that agree.
    _candidate: tuple[float, tuple[float, float, float], int] | None = None

    def condition(self, stamp: float | None, position, quaternion, received: float,
                  arrived: float | None = None) -> Pose | None:
        """The conditioned pose, or None (counted) when the sample is rejected. ``arrived``:
        the wall-clock arrival (s) where ``received`` is on simulation time."""
        self.counters.received += 1
        if stamp is None:
            stamp = received - self.config.latency_s
        stamp = float(stamp)
        p = (float(position[0]), float(position[1]), float(position[2]))
        q = (float(quaternion[0]), float(quaternion[1]), float(quaternion[2]),
             float(quaternion[3]))
        reason = self._check(stamp, p, q, received, arrived)
        if reason in ('out_of_order', 'outliers') and self._agrees(stamp, p):
            self.counters.reacquired += 1
            reason = None
        if reason is not None:
            setattr(self.counters, reason, getattr(self.counters, reason) + 1)
            self.last_rejection = reason
            return None
        self._note_gap(received)
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        # tuple.__new__: a named tuple's own constructor is a Python function (see vicon_stream)
        pose = tuple.__new__(Pose, (stamp, p, (q[0] / norm, q[1] / norm, q[2] / norm,
                                               q[3] / norm)))
        self.last, self.last_received = pose, received
        self._track, self._candidate = (stamp, p, arrived), None
        self.counters.published += 1
        return pose

    def _check(self, stamp: float, p: tuple, q: tuple, received: float,
               arrived: float | None) -> str | None:
        """The name of the failed check's counter, or None when the sample is good."""
        finite = math.isfinite
        if not (finite(stamp) and finite(p[0]) and finite(p[1]) and finite(p[2])
                and finite(q[0]) and finite(q[1]) and finite(q[2]) and finite(q[3])):
            return 'non_finite'
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            return 'bad_quaternion'
        if max(abs(p[0]), abs(p[1]), abs(p[2])) > self.config.max_position_m:
            return 'out_of_range'
        track = self._track
        if arrived is None:
            if stamp > received + self.config.max_future_s:
                return 'future'
        elif track is not None and track[2] is not None and (
                stamp - track[0] > arrived - track[2] + self.config.max_future_s
                and stamp > received + self.config.max_future_s):
            # On simulation time a stamp is ahead only if it is ahead of both clocks: /clock
            # lags the simulator on a busy machine, and lockstep runs faster than the wall
            # clock (across a 2.5 s mocap gap at 1.2x, the wall clock alone refused every
            # genuine pose after it, for good).
            return 'future'
        if track is None:
            return None
        if stamp <= track[0]:
            return 'out_of_order'
        return None if self._follows(track, stamp, p) else 'outliers'

    def _follows(self, before: tuple, stamp: float, p: tuple) -> bool:
        """Whether a pose at ``stamp``, ``p`` may follow ``before`` (stamp, position)."""
        dt = stamp - before[0]
        cfg = self.config
        return dt > 0.0 and math.dist(p, before[1]) <= cfg.max_speed_m_s * max(
            dt, cfg.min_interval_s)

    def _agrees(self, stamp: float, p: tuple) -> bool:
        """Add a pose refused for order or speed to the run of those that agree; whether the
        run is long enough to move the track to it."""
        c = self._candidate
        n = c[2] + 1 if c is not None and self._follows(c, stamp, p) else 1
        self._candidate = (stamp, p, n)
        return n >= self.config.reacquire_poses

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
        """Forget the track (the clock jumped back, the source restarted its numbering): the
        next plausible pose starts a new one; the counters are kept."""
        self.last = self.last_received = None
        self._track = self._candidate = None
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
