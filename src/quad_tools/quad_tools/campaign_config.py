"""Robustness campaign files (``config/campaigns/*.yaml``): what to sweep, for which controllers.

A campaign flies ``samples`` variations of one base scenario for each controller. Each sample's
true vehicle (mass, inertia, c_τ, drag, k_f, KV, motor lag) is drawn on its own; what the batch
simulator shares across a batch (the disturbance schedule and the sensor configuration) is
drawn once per batch of ``batch_size`` samples, so those samples share it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from quad_core.config import spec

#: Per-sample factors on the nominal airframe, as :meth:`Airframe.scaled` takes them.
FACTORS = ('mass', 'inertia', 'c_tau', 'drag', 'thrust_coefficient', 'kv',
           'motor_time_constant')
_SPAN = {'low': 0.0, 'high': 0.9}


def _check_range(name: str, pair: tuple[float, ...] | None) -> None:
    if pair is not None and pair[0] > pair[1]:
        raise ValueError(f'{name}: must be [low, high] with low <= high, got {list(pair)}')


@dataclass(frozen=True, kw_only=True)
class ImpulseSweep:
    """One half-sine impulse per batch, in place of the scenario's impulses."""

    #: The axis is drawn uniformly from these.
    axes: tuple[str, ...] = spec(('x', 'y', 'z'), choices=('x', 'y', 'z'))
    #: [low, high] signed peak force, N.
    peak_n: tuple[float, ...] = spec(low=-1000.0, high=1000.0, length=2, unit='N')
    #: [low, high] start time, s.
    t_s: tuple[float, ...] = spec(low=0.0, high=1e5, length=2, unit='s')
    width_s: float = spec(0.1, low=1e-3, high=10.0, unit='s')

    def __post_init__(self) -> None:
        if not self.axes:
            raise ValueError('axes: must name at least one of x, y, z')
        _check_range('peak_n', self.peak_n)
        _check_range('t_s', self.t_s)


@dataclass(frozen=True)
class Sweep:
    """Uncertainty ranges: relative half-ranges per sample, absolute ranges per batch."""

    #: ±fraction of the nominal value, drawn uniformly per sample.
    mass: float = spec(0.0, **_SPAN)
    inertia: float = spec(0.0, **_SPAN)
    c_tau: float = spec(0.0, **_SPAN)
    #: Up to ±100 %: zero drag is a valid vehicle.
    drag: float = spec(0.0, low=0.0, high=1.0)
    #: Rotor lift coefficient k_f.
    thrust_coefficient: float = spec(0.0, **_SPAN)
    #: Motor speed constant KV.
    kv: float = spec(0.0, **_SPAN)
    motor_time_constant: float = spec(0.0, **_SPAN)
    impulse: ImpulseSweep | None = spec(None)
    #: [low, high] factor on every white-noise σ of the IMU and the mocap, per batch.
    noise_scale: tuple[float, ...] | None = spec(None, low=0.0, high=100.0, length=2)
    #: [low, high] mocap latency, s, per batch.
    mocap_latency_s: tuple[float, ...] | None = spec(None, low=0.0, high=1.0, length=2,
                                                     unit='s')

    def __post_init__(self) -> None:
        _check_range('noise_scale', self.noise_scale)
        _check_range('mocap_latency_s', self.mocap_latency_s)

    @property
    def spans(self) -> dict[str, float]:
        """The per-sample half-ranges, by factor name."""
        return {name: getattr(self, name) for name in FACTORS}


@dataclass(frozen=True)
class SuccessBounds:
    """A sample succeeds when it does not diverge and meets every bound given."""

    #: Maximum 3D error after the scenario's settle_s, m.
    max_error_m: float = spec(low=0.0, low_open=True, unit='m')
    #: 3D RMSE over the whole run, m.
    rmse_m: float | None = spec(None, low=0.0, low_open=True, unit='m')
    yaw_max_error_rad: float | None = spec(None, low=0.0, low_open=True, unit='rad')


@dataclass(frozen=True)
class ControllerEntry:
    """A controller file to sweep, optionally on only the first ``max_samples`` samples."""

    #: A plain string names the controller alone: ``- paper_robust``.
    SHORTHAND: ClassVar[str] = 'name'
    name: str = spec()
    #: For controllers that run one vehicle at a time (RotorPy's SE3Control).
    max_samples: int | None = spec(None, low=1, high=10**7)


@dataclass(frozen=True, kw_only=True)
class Campaign:
    """One robustness campaign."""

    #: The base scenario, a name in config/scenarios/ or a path.
    scenario: str = spec()
    controllers: tuple[ControllerEntry, ...] = spec()
    samples: int = spec(low=1, high=10**7)
    #: Every sample is derived from (seed, sample index) alone.
    seed: int = spec(0, low=0, high=2**63 - 1)
    #: Samples per batch: one vectorized simulation, one distributed task, one draw of the
    #: disturbance and sensing.
    batch_size: int = spec(128, low=1, high=100000)
    #: Overrides the scenario's duration_s.
    duration_s: float | None = spec(None, low=0.0, low_open=True, high=1e5, unit='s')
    success: SuccessBounds = spec()
    sweep: Sweep = spec(Sweep())
    #: Worst cases listed per controller in summary.json.
    worst: int = spec(5, low=1, high=1000)

    def __post_init__(self) -> None:
        names = [c.name for c in self.controllers]
        if not names:
            raise ValueError('controllers: must list at least one controller')
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(f'controllers: {repeated[0]} is listed twice')

    def samples_for(self, entry: ControllerEntry) -> int:
        """How many samples this controller runs."""
        return min(self.samples, entry.max_samples or self.samples)
