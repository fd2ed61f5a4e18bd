"""A recorded path as the reference (``trajectory: {type: file}``).

The samples of a pose file (EuRoC, TUM, CSV, a bag topic; :mod:`quad_core.pose_files`) are
fitted per axis by a cubic smoothing spline (``scipy.interpolate.make_smoothing_spline``),
which minimizes Σ (y_i − g(t_i))² + λ ∫ g''² and so has continuous velocity and acceleration.
For samples h apart the spline acts as the filter 1 / (1 + λ h ω⁴) on the path; λ is set from
the configured cut-off, λ = 1 / (h (2π f_c)⁴): motion below f_c is kept, measurement noise
above it is not. The heading is fitted the same way (unwrapped) unless it is fixed.

The fitted path is then flown ``s`` times slower than recorded, t = s τ (speed ÷ s,
acceleration ÷ s²), with s the requested ``time_scale`` or, when that asks too much of the
airframe, the smallest scale that keeps, along the whole path:

- speed ≤ ``max_speed_m_s``, and acceleration ≤ ``max_accel_m_s2`` when given;
- tilt atan(|a_xy| / (g + a_z)) ≤ ``tilt_fraction`` × the controller's ``tilt_max_rad``;
- thrust |m (a + g e_z) + D v| ≤ ``thrust_fraction`` × the motors' full-voltage thrust.

The trajectory reports the fit error, the scale and what set it (report.json ``trajectory``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quad_core import pose_files
from quad_core.rotation import wrap_angle
from quad_core.types import ReferenceSample
from quad_smc.trajectory import Trajectory, _constant_yaw, _times

#: Fewest samples a fit takes, and the shortest recording, s.
MIN_SAMPLES, MIN_SPAN_S = 10, 0.5
#: Tilt assumed for a controller that declares no limit (RotorPy's SE(3)), rad.
DEFAULT_TILT_MAX_RAD = 0.6
#: Largest time scale searched.
MAX_TIME_SCALE = 1000.0


@dataclass(frozen=True)
class ReferenceLimits:
    """What the airframe and its controller can fly: the nominal model's numbers."""

    gravity_m_s2: float
    mass_kg: float
    #: Σ rotors k_f (KV·V_max)², N.
    max_thrust_n: float
    tilt_max_rad: float
    drag_n_s_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def of(cls, airframe: Any, controller: Any) -> ReferenceLimits:
        """From an Airframe and a controller config (its ``tilt_max_rad`` where it has one)."""
        rotors = len(airframe.layout[1])
        return cls(airframe.gravity_m_s2, airframe.mass_kg,
                   rotors * airframe.propulsion.max_lift_n,
                   float(getattr(controller, 'tilt_max_rad', DEFAULT_TILT_MAX_RAD)),
                   tuple(float(d) for d in airframe.drag_n_s_m))


@dataclass(frozen=True)
class Samples:
    """The recorded path: t (s from the first sample kept), position (N, 3), yaw (N,)."""

    source: str
    format: str
    t: np.ndarray
    position: np.ndarray
    yaw: np.ndarray


def resolve(path: str) -> Path:
    """The file as given, else under ``config/trajectories/``."""
    given = Path(path).expanduser()
    if given.exists() or given.is_absolute():
        return given
    from quad_core.config import config_root
    beside = config_root() / 'trajectories' / path
    return beside if beside.exists() else given


def _yaw(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def load_samples(path: str, fmt: str, topic: str, parent: str, child: str, start_s: float,
                 end_s: float | None) -> Samples:
    """The samples kept between ``start_s`` and ``end_s`` (s from the file's first sample).

    Raises ValueError naming the file for anything a fit cannot take.
    """
    file = resolve(path)
    if not file.exists():
        raise ValueError(f'path: {file}: no such file (nor under config/trajectories/)')
    try:
        poses = pose_files.read(file, fmt, topic, parent, child)
        poses.check()
        poses.check_increasing()
    except pose_files.PoseFileError as exc:
        raise ValueError(f'path: {exc}') from None
    if len(poses) == 0:
        raise ValueError(f'path: {file}: no poses')
    t = (poses.t_ns - poses.t_ns[0]) * 1e-9
    keep = (t >= start_s) & (t <= (math.inf if end_s is None else end_s))
    if keep.sum() < MIN_SAMPLES or np.ptp(t[keep]) < MIN_SPAN_S:
        raise ValueError(f'path: {file}: {int(keep.sum())} samples over '
                         f'{np.ptp(t[keep]) if keep.any() else 0:.3g} s between start_s and '
                         f'end_s; a fit needs {MIN_SAMPLES} over {MIN_SPAN_S:g} s')
    t = t[keep] - t[keep][0]
    return Samples(str(file), poses.format, t, poses.position[keep],
                   _yaw(poses.quaternion[keep]))


def smoothing_spline(t: np.ndarray, y: np.ndarray, cutoff_hz: float) -> Any:
    """The cubic smoothing spline of y(t) whose filter cut-off is ``cutoff_hz``."""
    from scipy.interpolate import make_smoothing_spline

    h = float(np.median(np.diff(t)))
    lam = 1.0 / (h * (2 * math.pi * cutoff_hz) ** 4)
    return make_smoothing_spline(t, y, lam=lam)


@dataclass(frozen=True)
class Fit:
    """The fitted path (in recorded time τ) and how far it is from the samples."""

    samples: Samples
    position: tuple[Any, Any, Any]
    yaw: Any
    rms_m: float
    max_m: float

    @property
    def duration_s(self) -> float:
        return float(self.samples.t[-1])

    def state(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration (N, 3) at recorded times τ (N,)."""
        return tuple(np.stack([s(tau, nu) for s in self.position], axis=-1) for nu in range(3))


@functools.lru_cache(maxsize=8)
def fitted(path: str, fmt: str, topic: str, parent: str, child: str, start_s: float,
           end_s: float | None, cutoff_hz: float) -> Fit:
    """The fit of a file's samples (read once per process for the same settings)."""
    return fit(load_samples(path, fmt, topic, parent, child, start_s, end_s), cutoff_hz)


def fit(samples: Samples, cutoff_hz: float) -> Fit:
    """Smoothing splines through the samples, and the residual."""
    splines = tuple(smoothing_spline(samples.t, samples.position[:, i], cutoff_hz)
                    for i in range(3))
    residual = np.linalg.norm(np.stack([s(samples.t) for s in splines], axis=-1)
                              - samples.position, axis=1)
    return Fit(samples, splines, smoothing_spline(samples.t, samples.yaw, cutoff_hz),
               float(np.sqrt(np.mean(residual ** 2))), float(np.max(residual)))


# --- time scaling --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Demand:
    """What the path asks at a time scale, at its worst point."""

    speed_m_s: float
    accel_m_s2: float
    tilt_rad: float
    #: Thrust over the motors' full-voltage thrust.
    thrust_fraction: float


def demand(v: np.ndarray, a: np.ndarray, scale: float, limits: ReferenceLimits) -> Demand:
    """The path's peaks when flown ``scale`` times slower (v, a in recorded time)."""
    v_s, a_s = v / scale, a / scale ** 2
    g = limits.gravity_m_s2
    tilt = np.arctan2(np.linalg.norm(a_s[:, :2], axis=1), g + a_s[:, 2])
    force = limits.mass_kg * (a_s + [0.0, 0.0, g]) + np.asarray(limits.drag_n_s_m) * v_s
    return Demand(float(np.max(np.linalg.norm(v_s, axis=1))),
                  float(np.max(np.linalg.norm(a_s, axis=1))), float(np.max(tilt)),
                  float(np.max(np.linalg.norm(force, axis=1)) / limits.max_thrust_n))


@dataclass(frozen=True)
class Bounds:
    """The scaling's limits, as configured against the airframe and controller."""

    max_speed_m_s: float
    max_accel_m_s2: float | None
    max_tilt_rad: float
    max_thrust_fraction: float

    def exceeded(self, d: Demand) -> list[str]:
        """The limits ``d`` breaks."""
        out = []
        if d.speed_m_s > self.max_speed_m_s:
            out.append('speed')
        if self.max_accel_m_s2 is not None and d.accel_m_s2 > self.max_accel_m_s2:
            out.append('acceleration')
        if d.tilt_rad > self.max_tilt_rad:
            out.append('tilt')
        if d.thrust_fraction > self.max_thrust_fraction:
            out.append('thrust')
        return out


def time_scale(f: Fit, requested: float, bounds: Bounds, limits: ReferenceLimits
               ) -> tuple[float, list[str]]:
    """The scale to fly at (the requested one, or the smallest above it within every bound),
    and the limits the requested one broke."""
    tau = np.union1d(f.samples.t, (f.samples.t[1:] + f.samples.t[:-1]) / 2)  # and midpoints
    _, v, a = f.state(tau)
    broken = bounds.exceeded(demand(v, a, requested, limits))
    if not broken:
        return requested, []
    if bounds.exceeded(demand(v, a, MAX_TIME_SCALE, limits)):
        raise ValueError(f'even {MAX_TIME_SCALE:g} times slower the path exceeds '
                         f'{", ".join(bounds.exceeded(demand(v, a, MAX_TIME_SCALE, limits)))} '
                         '(can the airframe hover within thrust_fraction?)')
    low, high = requested, MAX_TIME_SCALE
    for _ in range(60):  # the demands fall as the path slows down
        mid = math.sqrt(low * high)
        low, high = (low, mid) if not bounds.exceeded(demand(v, a, mid, limits)) else (mid, high)
        if high / low < 1 + 1e-6:
            break
    return high, broken



# --- the trajectory ------------------------------------------------------------------------------

class FileTrajectory(Trajectory):
    """The fitted path flown ``time_scale`` times slower; before its start it holds the first
    point, after its end the last (at rest)."""

    def __init__(self, cfg: Any, limits: ReferenceLimits | None = None) -> None:
        self.cfg = cfg
        self.fit = fitted(cfg.path, cfg.format, cfg.topic, cfg.parent_frame, cfg.child_frame,
                          cfg.start_s, cfg.end_s, cfg.cutoff_hz)
        self.limits = limits
        self.bounds_used = None if limits is None else Bounds(
            cfg.max_speed_m_s, cfg.max_accel_m_s2, cfg.tilt_fraction * limits.tilt_max_rad,
            cfg.thrust_fraction)
        self.scale, self.limited_by = (cfg.time_scale, []) if limits is None else \
            time_scale(self.fit, cfg.time_scale, self.bounds_used, limits)
        self.duration_s = self.scale * self.fit.duration_s
        self.segment_names = ['file']
        self._offset = np.asarray(cfg.offset, dtype=float)

    def sample(self, t: float | np.ndarray) -> ReferenceSample:
        t = _times(t)
        s = self.scale
        tau = np.clip(t / s, 0.0, self.fit.duration_s)
        p, v, a = self.fit.state(tau)
        moving = ((t >= 0.0) & (t <= self.duration_s))[:, None]
        p, v, a = p + self._offset, np.where(moving, v / s, 0.0), np.where(moving, a / s ** 2, 0.0)
        if self.cfg.yaw == 'fixed':
            return ReferenceSample(p, v, a, *_constant_yaw(self.cfg.yaw_rad, t.size))
        y = self.fit.yaw
        rate, accel = (np.where(moving[:, 0], y(tau, nu) / s ** nu, 0.0) for nu in (1, 2))
        return ReferenceSample(p, v, a, wrap_angle(y(tau)), rate, accel)

    def describe(self) -> dict[str, Any]:
        """report.json's ``trajectory`` block: the source, the fit and the scaling."""
        f, cfg = self.fit, self.cfg
        _, v_end, _ = f.state(np.array([f.duration_s]))
        out: dict[str, Any] = {
            'type': 'file', 'path': f.samples.source, 'format': f.samples.format,
            'samples': len(f.samples.t), 'recorded_duration_s': f.duration_s,
            'cutoff_hz': cfg.cutoff_hz, 'fit_rms_m': f.rms_m, 'fit_max_m': f.max_m,
            'time_scale_requested': cfg.time_scale, 'time_scale': self.scale,
            'time_scale_limited_by': self.limited_by, 'duration_s': self.duration_s,
            'end_speed_m_s': float(np.linalg.norm(v_end)) / self.scale}
        if self.limits is not None:
            tau = np.union1d(f.samples.t, (f.samples.t[1:] + f.samples.t[:-1]) / 2)
            _, v, a = f.state(tau)
            b = self.bounds_used
            out['peak'] = dataclasses.asdict(demand(v, a, self.scale, self.limits))
            out['bounds'] = {'speed_m_s': b.max_speed_m_s, 'accel_m_s2': b.max_accel_m_s2,
                             'tilt_rad': b.max_tilt_rad,
                             'thrust_fraction': b.max_thrust_fraction}
        return out
