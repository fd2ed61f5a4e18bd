"""report.json and timeseries.csv of a run."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from quad_core.config import ConfigError
from quad_sim.disturbance import Impulse
from quad_tools.metrics import BatchMetrics, touchdown_speed_m_s
from quad_tools.runner import Recording, Setup

#: An impulse is recovered once the 3D error is back within this and stays there, m.
RECOVERY_BAND_M = 0.05


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def disturbance_response(setup: Setup, rec: Recording) -> list[dict[str, Any]]:
    """Per impulse: peak 3D error and recovery time, each up to the next impulse or the end."""
    impulses = sorted((d for d in setup.scenario.disturbances if isinstance(d, Impulse)),
                      key=lambda d: d.t_s)
    ends = [d.t_s for d in impulses[1:]] + [math.inf]
    error = rec.error
    rows = []
    for d, end in zip(impulses, ends):
        window = (rec.t >= d.t_s) & (rec.t < end)
        err, t = error[window], rec.t[window]
        outside = np.flatnonzero(~(err <= RECOVERY_BAND_M))
        if len(err) == 0 or (len(outside) and outside[-1] == len(err) - 1):
            recovery = None
        else:
            recovery = float(t[outside[-1] + 1] - d.t_s) if len(outside) else 0.0
        rows.append({'t': d.t_s, 'axis': d.axis, 'peak_n': d.peak_n,
                     'peak_error_m': _finite(np.max(err)) if len(err) else None,
                     'recovery_s': recovery})
    return rows


def vehicle_summary(metrics: BatchMetrics, index: int) -> dict[str, Any]:
    """The headline metrics of one vehicle of the batch."""
    return {'rmse_m': _finite(metrics.rmse[index]),
            'max_error_m': _finite(metrics.max_error[index]),
            'yaw_max_error_rad': _finite(metrics.max_yaw_error[index]),
            'diverged': bool(metrics.diverged[index])}


def monte_carlo_summary(metrics: BatchMetrics, seed: int) -> dict[str, Any]:
    """The batch distribution of the maximum error after settle."""
    err = np.where(metrics.diverged, np.inf, metrics.max_error)
    return {'samples': metrics.n, 'seed': seed, 'diverged': int(metrics.diverged.sum()),
            'max_error_m': {'max': _finite(np.max(err)),
                            'p95': _finite(np.percentile(err, 95, method='higher')),
                            'median': _finite(np.median(err))}}


def touchdown(rec: Recording) -> float | None:
    """The true vertical speed at the recording's first ground contact, m/s (None: none)."""
    return touchdown_speed_m_s(rec.position[:, 2], rec.velocity[:, 2])


def build_report(setup: Setup, name: str, summary: dict[str, Any], rec: Recording,
                 monte_carlo: dict[str, Any] | None) -> dict[str, Any]:
    """Every key of report.json."""
    sc = setup.scenario
    report = {'scenario': name, 'controller': setup.controller.name, 'plant': sc.plant,
              'duration_s': sc.duration_s, 'settle_s': sc.settle_s, **summary,
              # Only the SMC has an eq. (13) gain condition; null for the baselines.
              'gain_check': getattr(setup.controller, 'gain_check', None),
              'disturbances': disturbance_response(setup, rec), 'sensing': rec.sensing,
              'touchdown_speed_m_s': touchdown(rec)}
    if (reference := setup.trajectory.describe()) is not None:  # a recorded path's fit
        report['trajectory'] = reference
    if sc.paper is not None:
        report['paper'] = dataclasses.asdict(sc.paper)
    if monte_carlo is not None:
        report['monte_carlo'] = monte_carlo
    return report


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_report(report: dict[str, Any], path: Path) -> None:
    """Write JSON with non-finite numbers as null."""
    path.write_text(json.dumps(_jsonable(report), indent=2, allow_nan=False) + '\n')


CSV_COLUMNS = ('t,x,y,z,vx,vy,vz,roll,pitch,yaw,x_d,y_d,z_d,yaw_d,F,tau1,tau2,tau3,'
               'V1,V2,V3,V4,roll_d,pitch_d,yaw_sp,s_x,s_y,s_z,s_theta,s_phi,s_psi,error_3d')


def write_timeseries(rec: Recording, path: Path) -> None:
    """One row per control step, SI units (m, m/s, rad, N, N·m, V)."""
    table = np.column_stack([rec.t, rec.position, rec.velocity, rec.euler, rec.ref_position,
                             rec.ref_yaw, rec.wrench, rec.voltage, rec.attitude_setpoint,
                             rec.surface, rec.error])
    np.savetxt(path, table, delimiter=',', header=CSV_COLUMNS, comments='', fmt='%.9g')


def check_output(out: Path, marker: str | None = 'report.json') -> None:
    """Refuse an output folder that :func:`replace_output` must not replace: anything but a
    missing path, an empty folder or a previous run's output (a folder holding ``marker``).
    With ``marker`` None, ``out`` is a folder runs are added to: any folder will do."""
    try:
        if out.is_symlink() or (out.exists() and not out.is_dir()):
            kind = 'a link' if out.is_symlink() else 'a file'
            raise ConfigError(f'--out {out}: is {kind}, not a folder; refusing to replace it')
        if (marker is not None and out.is_dir() and any(out.iterdir())
                and not (out / marker).is_file()):
            raise ConfigError(f'--out {out}: exists and is not a previous run (no {marker}); '
                              'refusing to replace it')
        parent = next(p for p in out.absolute().parents if p.exists())
    except OSError as exc:
        raise ConfigError(f'--out {out}: cannot inspect it: {exc.strerror}') from exc
    if not parent.is_dir():
        raise ConfigError(f'--out {out}: {parent} is a file, not a folder')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f'--out {out}: cannot write in {parent}')


def replace_output(out: Path, marker: str = 'report.json') -> None:
    """Create ``out``, replacing a previous run's output (see :func:`check_output`); never a
    file or an unrelated folder."""
    check_output(out, marker)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
