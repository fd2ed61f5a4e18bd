"""Reference trajectories: the helix of eq. (14), a hover point, segmented missions (Fig. 10),
and a recorded path (:mod:`quad_smc.trajectory_file`).

Every trajectory gives the analytic position, velocity and acceleration the SMC of eq. (6)-(11)
needs, vectorized over time, and the per-axis bounds v̄, ā that feed the gain condition (13).
A segmented mission (errata, Section 4) chains takeoff, landing, hover, line and circle
segments. Each starts where the previous one ends, and velocity must be continuous at every
junction; acceleration may jump there.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np
from numpy.polynomial import polynomial as poly

from quad_core.config import spec
from quad_core.types import ReferenceSample

if TYPE_CHECKING:
    from quad_smc.trajectory_file import ReferenceLimits

#: Largest velocity jump accepted at a segment junction, m/s.
VELOCITY_TOLERANCE_M_S = 1e-6
#: Largest distance of a circle's start from its rim, relative to max(1 m, radius).
RIM_TOLERANCE = 1e-6

_XYZ = {'length': 3, 'low': -1e4, 'high': 1e4, 'unit': 'm'}
_DURATION = {'low': 0.0, 'low_open': True, 'high': 1e6, 'unit': 's'}
_YAW = {'low': -math.pi, 'high': math.pi, 'unit': 'rad'}


# --- configuration -------------------------------------------------------------------------------

@dataclass(frozen=True)
class HelixConfig:
    """Eq. (14): x = r cos ωt, y = r sin ωt, z = z0 + v_z t, ψ = const; defaults as printed."""

    KIND: ClassVar[str] = 'helix'
    radius_m: float = spec(0.05, low=0.0, high=1e4, unit='m')
    angular_rate_rad_s: float = spec(0.2, low=-100.0, high=100.0, unit='rad/s')
    altitude_m: float = spec(0.2, low=-1e4, high=1e4, unit='m')
    climb_rate_m_s: float = spec(0.001, low=-100.0, high=100.0, unit='m/s')
    yaw_rad: float = spec(1.0471975511965976, **_YAW)


@dataclass(frozen=True)
class HoverConfig:
    """Hold one point and heading."""

    KIND: ClassVar[str] = 'hover'
    position: tuple[float, ...] = spec(**_XYZ)
    yaw_rad: float = spec(0.0, **_YAW)


@dataclass(frozen=True)
class TakeoffSegment:
    """Vertical minimum-jerk (quintic) climb from rest to ``altitude_m``, ending at rest."""

    KIND: ClassVar[str] = 'takeoff'
    altitude_m: float = spec(low=0.0, low_open=True, high=1e4, unit='m')
    duration_s: float = spec(**_DURATION)


@dataclass(frozen=True)
class LandingSegment:
    """Vertical minimum-jerk (quintic) descent from rest down to z = 0, ending at rest."""

    KIND: ClassVar[str] = 'landing'
    duration_s: float = spec(**_DURATION)


@dataclass(frozen=True)
class HoverSegment:
    """Hold the current point (it must be reached at rest)."""

    KIND: ClassVar[str] = 'hover'
    duration_s: float = spec(**_DURATION)


@dataclass(frozen=True)
class LineSegment:
    """Straight line to ``to``; s(t) is the cubic matching the start and end speeds.

    The start speed is the incoming one, which must point along the line (or be zero). Without
    ``end_speed_m_s`` the motion is uniform, so the duration must equal length / start speed.
    With end speed 2L/T − v0 the motion is uniformly accelerated.
    """

    KIND: ClassVar[str] = 'line'
    to: tuple[float, ...] = spec(**_XYZ)
    duration_s: float = spec(**_DURATION)
    end_speed_m_s: float | None = spec(None, low=0.0, high=1e3, unit='m/s')


@dataclass(frozen=True)
class CircleSegment:
    """Uniform horizontal circle about ``center``; ``sweep_rad`` > 0 is counter-clockwise.

    It starts on the rim at the center's height and must be entered tangentially at the speed
    radius · |sweep| / duration.
    """

    KIND: ClassVar[str] = 'circle'
    center: tuple[float, ...] = spec(**_XYZ)
    radius_m: float = spec(low=0.0, low_open=True, high=1e4, unit='m')
    sweep_rad: float = spec(low=-1e3, high=1e3, unit='rad')
    duration_s: float = spec(**_DURATION)


Segment = TakeoffSegment | LandingSegment | HoverSegment | LineSegment | CircleSegment


@dataclass(frozen=True)
class SegmentsConfig:
    """A mission of segments flown in order from ``start`` (at rest) at a constant yaw."""

    KIND: ClassVar[str] = 'segments'
    segments: tuple[Segment, ...] = spec()
    start: tuple[float, ...] = spec((0.0, 0.0, 0.0), **_XYZ)
    yaw_rad: float = spec(0.0, **_YAW)

    def __post_init__(self) -> None:
        _plan(self)


@dataclass(frozen=True)
class FileConfig:
    """A recorded path, fitted and time-scaled to the airframe (:mod:`quad_smc.trajectory_file`).

    The file is read and fitted on load, so a bad file, format or range is a config error.
    """

    KIND: ClassVar[str] = 'file'
    #: The file (or bag), as given or under ``config/trajectories/``.
    path: str = spec()
    format: str = spec('auto', choices=('auto', 'euroc', 'euroc_groundtruth', 'tum', 'csv',
                                        'bag'))
    #: A bag's pose topic, and for a tf topic its parent and child frames.
    topic: str = spec('')
    parent_frame: str = spec('')
    child_frame: str = spec('')
    #: Fly the recording this many times slower (raised where the airframe needs it).
    time_scale: float = spec(1.0, low=0.01, high=1000.0, unit='')
    #: The part of the file flown, s from its first sample (end: to the end).
    start_s: float = spec(0.0, low=0.0, high=1e6, unit='s')
    end_s: float | None = spec(None, low=0.0, low_open=True, high=1e6, unit='s')
    #: Added to every position of the file.
    offset: tuple[float, ...] = spec((0.0, 0.0, 0.0), **_XYZ)
    #: The heading: the file's (``file``) or ``yaw_rad`` (``fixed``).
    yaw: str = spec('file', choices=('file', 'fixed'))
    yaw_rad: float = spec(0.0, **_YAW)
    #: The smoothing spline's cut-off: motion above it is taken for noise.
    cutoff_hz: float = spec(2.0, low=0.01, high=100.0, unit='Hz')
    max_speed_m_s: float = spec(5.0, low=0.0, low_open=True, high=100.0, unit='m/s')
    max_accel_m_s2: float | None = spec(None, low=0.0, low_open=True, high=100.0, unit='m/s^2')
    #: Shares of the controller's tilt_max_rad and of the motors' full thrust the path may use.
    tilt_fraction: float = spec(0.8, low=0.0, low_open=True, high=1.0)
    thrust_fraction: float = spec(0.8, low=0.0, low_open=True, high=1.0)

    def __post_init__(self) -> None:
        from quad_smc.trajectory_file import fitted
        if self.format == 'bag' and not self.topic:
            raise ValueError('topic: a bag needs its pose topic')
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f'end_s: must be after start_s ({self.start_s:g} s), '
                             f'got {self.end_s:g}')
        fitted(self.path, self.format, self.topic, self.parent_frame, self.child_frame,
               self.start_s, self.end_s, self.cutoff_hz)


TrajectoryConfig = HelixConfig | HoverConfig | SegmentsConfig | FileConfig


# --- segment geometry ----------------------------------------------------------------------------

State = tuple[np.ndarray, np.ndarray, np.ndarray]


class _Piece(Protocol):
    kind: str
    duration: float

    def state(self, t: np.ndarray) -> State:
        """Position, velocity and acceleration (n, 3) at local times t (n,)."""


@dataclass(frozen=True)
class _Straight:
    """p(t) = p0 + u s(t), s a polynomial in t (hover, takeoff, landing, line)."""

    kind: str
    duration: float
    p0: np.ndarray
    u: np.ndarray
    coeffs: np.ndarray

    def state(self, t: np.ndarray) -> State:
        c1, c2 = poly.polyder(self.coeffs), poly.polyder(self.coeffs, 2)
        s, ds, dds = (poly.polyval(t, c)[:, None] for c in (self.coeffs, c1, c2))
        return self.p0 + s * self.u, ds * self.u, dds * self.u


@dataclass(frozen=True)
class _Arc:
    """Uniform horizontal circle: p = c + r (cos θ, sin θ, 0), θ = θ0 + ω t."""

    kind: str
    duration: float
    center: np.ndarray
    radius: float
    theta0: float
    omega: float

    def state(self, t: np.ndarray) -> State:
        th = self.theta0 + self.omega * t
        cos, sin, zero = np.cos(th), np.sin(th), np.zeros_like(th)
        r, w = self.radius, self.omega
        p = self.center + r * np.stack([cos, sin, zero], axis=-1)
        v = r * w * np.stack([-sin, cos, zero], axis=-1)
        a = -r * w * w * np.stack([cos, sin, zero], axis=-1)
        return p, v, a


def _minimum_jerk(length: float, duration: float) -> np.ndarray:
    """Rest-to-rest quintic s = L (10τ³ − 15τ⁴ + 6τ⁵), τ = t/T, as coefficients in t."""
    return length * np.array([0, 0, 0, 10, -15, 6]) / duration ** np.arange(6)


def _hermite_cubic(length: float, v0: float, v1: float, duration: float) -> np.ndarray:
    """s(0) = 0, ṡ(0) = v0, s(T) = L, ṡ(T) = v1; the t³ term vanishes when v1 = 2L/T − v0."""
    big_t = duration
    a = (3 * length - (2 * v0 + v1) * big_t) / big_t**2
    b = ((v0 + v1) * big_t - 2 * length) / big_t**3
    return np.array([0.0, v0, a, b])


def _fmt(v: np.ndarray) -> str:
    return '(' + ', '.join(f'{x:.6g}' for x in v) + ')'


def _vertical(kind: str, p: np.ndarray, z_to: float, duration: float) -> _Straight:
    dz = z_to - p[2]
    coeffs = _minimum_jerk(abs(dz), duration)
    return _Straight(kind, duration, p, np.array([0.0, 0.0, math.copysign(1.0, dz)]), coeffs)


def _takeoff(seg: TakeoffSegment, p: np.ndarray, v: np.ndarray) -> _Straight:
    if seg.altitude_m <= p[2]:
        raise ValueError(f'climbs to {seg.altitude_m:g} m from z = {p[2]:.6g} m; the altitude '
                         'must be above the start (use a line to descend)')
    return _vertical('takeoff', p, seg.altitude_m, seg.duration_s)


def _landing(seg: LandingSegment, p: np.ndarray, v: np.ndarray) -> _Straight:
    if p[2] <= 0.0:
        raise ValueError(f'starts at z = {p[2]:.6g} m, already on the ground')
    return _vertical('landing', p, 0.0, seg.duration_s)


def _hover(seg: HoverSegment, p: np.ndarray, v: np.ndarray) -> _Straight:
    return _Straight('hover', seg.duration_s, p, np.zeros(3), np.zeros(1))


def _line(seg: LineSegment, p: np.ndarray, v: np.ndarray) -> _Straight:
    delta = np.asarray(seg.to, dtype=float) - p
    length = float(np.linalg.norm(delta))
    if length < 1e-9:
        raise ValueError(f'ends where it starts, at {_fmt(p)} m; use a hover segment')
    u, big_t = delta / length, seg.duration_s
    v0 = max(float(v @ u), 0.0)
    v1 = v0 if seg.end_speed_m_s is None else seg.end_speed_m_s
    if seg.end_speed_m_s is None:
        _check_uniform(length, v0, big_t)
    coeffs = _hermite_cubic(length, v0, v1, big_t)
    _check_forward(coeffs, big_t)
    return _Straight('line', big_t, p, u, coeffs)


def _check_uniform(length: float, v0: float, duration: float) -> None:
    """Without an end speed a line is uniform: its duration must be length / speed."""
    if v0 <= VELOCITY_TOLERANCE_M_S:
        raise ValueError('starts at rest, so uniform motion cannot cover it; give end_speed_m_s')
    if abs(v0 * duration - length) > 1e-6 * max(1.0, length):
        raise ValueError(f'uniform motion at {v0:.6g} m/s covers {v0 * duration:.6g} m in '
                         f'{duration:g} s but the line is {length:.6g} m long; set duration_s '
                         f'to {length / v0:.12g} or give end_speed_m_s')


def _check_forward(coeffs: np.ndarray, duration: float) -> None:
    """The speed along the line must not turn negative (the cubic must not overshoot)."""
    c1 = poly.polyder(coeffs)
    times = [0.0, duration] + [r.real for r in poly.polyroots(poly.polyder(c1))
                                if abs(r.imag) < 1e-12 and 0.0 < r.real < duration]
    slowest = float(poly.polyval(np.array(times), c1).min()) if len(c1) else 0.0
    if slowest < -VELOCITY_TOLERANCE_M_S:
        raise ValueError(f'would reverse along the line (speed reaches {slowest:.6g} m/s); '
                         'change duration_s or end_speed_m_s')


def _circle(seg: CircleSegment, p: np.ndarray, v: np.ndarray) -> _Arc:
    c, r = np.asarray(seg.center, dtype=float), seg.radius_m
    rel = p - c
    off = math.hypot(math.hypot(rel[0], rel[1]) - r, rel[2])
    if off > RIM_TOLERANCE * max(1.0, r):
        raise ValueError(f'starts {off:.6g} m off the rim: it starts at {_fmt(p)} m, and the '
                         f'rim has radius {r:g} m about {_fmt(c)} m at z = {c[2]:g} m')
    if seg.sweep_rad == 0.0:
        raise ValueError('sweep_rad must be non-zero')
    theta0 = math.atan2(rel[1], rel[0])
    return _Arc('circle', seg.duration_s, c, r, theta0, seg.sweep_rad / seg.duration_s)


_BUILDERS = {'takeoff': _takeoff, 'landing': _landing, 'hover': _hover, 'line': _line,
             'circle': _circle}
_ENTRY_HINTS = {
    'takeoff': 'a takeoff must start at rest',
    'landing': 'a landing must start at rest',
    'hover': 'a hover must be reached at rest',
    'line': 'a line must start along the incoming velocity, or from rest',
    'circle': 'a circle must be entered tangentially at speed radius * |sweep| / duration',
}


def _endpoint(piece: _Piece, t: float) -> tuple[np.ndarray, np.ndarray]:
    p, v, _ = piece.state(np.array([t]))
    return p[0], v[0]


def _check_entry(piece: _Piece, v_in: np.ndarray) -> None:
    _, v_start = _endpoint(piece, 0.0)
    jump = float(np.linalg.norm(v_start - v_in))
    if jump > VELOCITY_TOLERANCE_M_S:
        raise ValueError(f'velocity jumps by {jump:.6g} m/s at its start: it arrives at '
                         f'{_fmt(v_in)} m/s and starts at {_fmt(v_start)} m/s; '
                         f'{_ENTRY_HINTS[piece.kind]}')


def _build_piece(seg: Segment, p: np.ndarray, v: np.ndarray) -> _Piece:
    if not seg.duration_s > 0.0:
        raise ValueError(f'duration_s must be positive, got {seg.duration_s!r}')
    if getattr(seg, 'end_speed_m_s', None) is not None and seg.end_speed_m_s < 0.0:
        raise ValueError(f'end_speed_m_s must be non-negative, got {seg.end_speed_m_s!r}')
    piece = _BUILDERS[seg.KIND](seg, p, v)
    _check_entry(piece, v)
    return piece


def _plan(cfg: SegmentsConfig) -> list[_Piece]:
    """Chain the segments from ``start`` at rest, validating each junction (ValueError)."""
    if not cfg.segments:
        raise ValueError('segments: give at least one segment')
    p, v = np.asarray(cfg.start, dtype=float), np.zeros(3)
    pieces: list[_Piece] = []
    for i, seg in enumerate(cfg.segments):
        try:
            piece = _build_piece(seg, p, v)
        except ValueError as exc:
            raise ValueError(f'segments[{i}] ({seg.KIND}): {exc}') from None
        pieces.append(piece)
        p, v = _endpoint(piece, piece.duration)
    return pieces


# --- trajectories --------------------------------------------------------------------------------

def _times(t: float | np.ndarray) -> np.ndarray:
    times = np.atleast_1d(np.asarray(t, dtype=float))
    if times.ndim != 1:
        raise ValueError(f't must be a float or a 1-D array, got shape {times.shape}')
    return times


def _constant_yaw(yaw: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.full(n, yaw), np.zeros(n), np.zeros(n)


class Trajectory(ABC):
    """A reference: ``sample(t)`` at T instants, plus the bounds v̄, ā of eq. (13)."""

    #: Natural length, s (inf for endless references).
    duration_s: float
    #: Segment kinds in order; one entry for single-piece references.
    segment_names: list[str]

    @abstractmethod
    def sample(self, t: float | np.ndarray) -> ReferenceSample:
        """The reference at t (s, float or (T,)); arrays have leading axis T (T = 1 for a float)."""

    def segment_at(self, t: float | np.ndarray) -> np.ndarray:
        """Index (T,) of the active segment at each t."""
        return np.zeros(_times(t).shape, dtype=int)

    def bounds(self, duration_s: float | None = None,
               samples: int = 20001) -> tuple[np.ndarray, np.ndarray]:
        """Max |velocity| (3,) m/s and |acceleration| (3,) m/s² per axis over [0, duration_s].

        Defaults to the natural duration. Sampled densely, and at both sides of every junction.
        """
        horizon = self._horizon(duration_s)
        t = np.union1d(np.linspace(0.0, horizon, samples), self._junction_times(horizon))
        ref = self.sample(t)
        return np.abs(ref.velocity).max(axis=0), np.abs(ref.acceleration).max(axis=0)

    def _horizon(self, duration_s: float | None) -> float:
        horizon = self.duration_s if duration_s is None else duration_s
        if not (math.isfinite(horizon) and horizon >= 0.0):
            raise ValueError(f'bounds needs a finite duration_s >= 0, got {horizon!r}')
        return horizon

    def _junction_times(self, horizon: float) -> np.ndarray:
        return np.zeros(0)

    def describe(self) -> dict | None:
        """What report.json says of the reference beyond the scenario's own keys (None)."""
        return None


class HelixTrajectory(Trajectory):
    """Eq. (14a)-(14d)."""

    def __init__(self, cfg: HelixConfig) -> None:
        self.cfg = cfg
        self.duration_s = math.inf
        self.segment_names = ['helix']

    def sample(self, t: float | np.ndarray) -> ReferenceSample:
        t = _times(t)
        c = self.cfg
        r, w = c.radius_m, c.angular_rate_rad_s
        cos, sin, ones = np.cos(w * t), np.sin(w * t), np.ones_like(t)
        p = np.stack([r * cos, r * sin, c.altitude_m + c.climb_rate_m_s * t], axis=-1)
        v = np.stack([-r * w * sin, r * w * cos, c.climb_rate_m_s * ones], axis=-1)
        a = np.stack([-r * w * w * cos, -r * w * w * sin, 0.0 * ones], axis=-1)
        return ReferenceSample(p, v, a, *_constant_yaw(c.yaw_rad, t.size))

    def bounds(self, duration_s: float | None = None,
               samples: int = 20001) -> tuple[np.ndarray, np.ndarray]:
        """Exact per-axis maxima over [0, duration_s] (the supremum when it is omitted)."""
        c = self.cfg
        r, w = c.radius_m, abs(c.angular_rate_rad_s)
        horizon = math.inf if duration_s is None else self._horizon(duration_s)
        phase = w * horizon
        sin_max = 1.0 if phase >= math.pi / 2 else math.sin(phase)
        v_bar = np.array([r * w * sin_max, r * w, abs(c.climb_rate_m_s)])
        a_bar = np.array([r * w * w, r * w * w * sin_max, 0.0])
        return v_bar, a_bar


class HoverTrajectory(Trajectory):
    """A fixed point and heading."""

    def __init__(self, cfg: HoverConfig) -> None:
        self.cfg = cfg
        self.duration_s = math.inf
        self.segment_names = ['hover']

    def sample(self, t: float | np.ndarray) -> ReferenceSample:
        n = _times(t).size
        p = np.tile(np.asarray(self.cfg.position, dtype=float), (n, 1))
        zero = np.zeros((n, 3))
        return ReferenceSample(p, zero, zero.copy(), *_constant_yaw(self.cfg.yaw_rad, n))


class SegmentsTrajectory(Trajectory):
    """A segmented mission; before t = 0 it holds the start, after the end the final point."""

    def __init__(self, cfg: SegmentsConfig) -> None:
        self.cfg = cfg
        self._pieces = _plan(cfg)
        durations = np.array([piece.duration for piece in self._pieces])
        #: Segment start times, then the end time, s: (n + 1,).
        self.breakpoints_s = np.concatenate([[0.0], np.cumsum(durations)])
        self.duration_s = float(self.breakpoints_s[-1])
        self.segment_names = [piece.kind for piece in self._pieces]

    def segment_at(self, t: float | np.ndarray) -> np.ndarray:
        """Index (T,) of the active segment; 0 before the start, the last one after the end."""
        idx = np.searchsorted(self.breakpoints_s, _times(t), side='right') - 1
        return np.clip(idx, 0, len(self._pieces) - 1)

    def sample(self, t: float | np.ndarray) -> ReferenceSample:
        t = _times(t)
        tc = np.clip(t, 0.0, self.duration_s)
        idx = self.segment_at(tc)
        p, v, a = (np.empty((t.size, 3)) for _ in range(3))
        for i, piece in enumerate(self._pieces):
            mask = idx == i
            if mask.any():
                p[mask], v[mask], a[mask] = piece.state(tc[mask] - self.breakpoints_s[i])
        outside = (t < 0.0) | (t > self.duration_s)
        v[outside], a[outside] = 0.0, 0.0
        return ReferenceSample(p, v, a, *_constant_yaw(self.cfg.yaw_rad, t.size))

    def _junction_times(self, horizon: float) -> np.ndarray:
        inner = self.breakpoints_s[(self.breakpoints_s > 0.0) & (self.breakpoints_s <= horizon)]
        return np.concatenate([inner, np.nextafter(inner, -np.inf)])


def build_trajectory(cfg: TrajectoryConfig, limits: ReferenceLimits | None = None
                     ) -> Trajectory:
    """The trajectory object for a parsed config; a recorded path is time-scaled within
    ``limits`` (the airframe's and controller's) when given."""
    if isinstance(cfg, HelixConfig):
        return HelixTrajectory(cfg)
    if isinstance(cfg, HoverConfig):
        return HoverTrajectory(cfg)
    if isinstance(cfg, SegmentsConfig):
        return SegmentsTrajectory(cfg)
    if isinstance(cfg, FileConfig):
        from quad_smc.trajectory_file import FileTrajectory
        return FileTrajectory(cfg, limits)
    raise TypeError(f'not a trajectory config: {cfg!r}')
