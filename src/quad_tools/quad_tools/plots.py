"""PNG figures of a run, in the manner of the paper's Figs. 4–8."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quad_tools.runner import Recording  # noqa: E402

#: Longest series drawn; longer runs are decimated evenly.
MAX_POINTS = 6000


def _grid(rows: int, title: str, t_label: bool = True) -> tuple[plt.Figure, np.ndarray]:
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.1 * rows), sharex=True)
    fig.suptitle(title)
    if t_label:
        axes[-1].set_xlabel('t (s)')
    return fig, np.atleast_1d(axes)


def _save(fig: plt.Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _finite(t: np.ndarray, *series: np.ndarray) -> tuple[np.ndarray, ...]:
    """t and the series at the samples where all are finite, at most MAX_POINTS of them.

    A signal recorded at a lower rate than the timeline (the controller's telemetry, one row
    in five) is NaN between its samples: drawn with the NaN, no two points would join."""
    keep = np.all([np.isfinite(s).reshape(len(t), -1).all(axis=1) for s in series], axis=0)
    step = max(1, int(keep.sum()) // MAX_POINTS)
    return tuple(a[keep][::step] for a in (t, *series))


def _plot(ax: plt.Axes, t: np.ndarray, y: np.ndarray, *args, **kwargs) -> None:
    ax.plot(*_finite(t, y), *args, **kwargs)


def tracking(rec: Recording) -> plt.Figure:
    """Fig. 4: desired and actual x, y, z and ψ."""
    fig, axes = _grid(4, 'Desired and actual trajectories')
    desired = np.column_stack([rec.ref_position, rec.ref_yaw])
    actual = np.column_stack([rec.position, rec.euler[:, 2]])
    for ax, label, d, a in zip(axes, ('x (m)', 'y (m)', 'z (m)', 'ψ (rad)'), desired.T,
                               actual.T):
        _plot(ax, rec.t, d, 'k--', lw=1.2, label='desired')
        _plot(ax, rec.t, a, 'C0', lw=1.0, label='actual')
        ax.set_ylabel(label)
    axes[0].legend(loc='upper right')
    return fig


def path_3d(rec: Recording) -> plt.Figure:
    """Fig. 5: desired and actual path in 3D."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection='3d')
    ax.plot(*_finite(rec.t, rec.ref_position)[1].T, 'k--', lw=1.2, label='desired')
    ax.plot(*_finite(rec.t, rec.position)[1].T, 'C0', lw=1.0, label='actual')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_zlabel('z (m)')
    ax.legend()
    ax.set_title('Desired and actual path')
    return fig


def control_inputs(rec: Recording) -> plt.Figure:
    """Fig. 6: F, τ1, τ2, τ3, and the motor voltages as their mean and min–max band."""
    fig, axes = _grid(5, 'Control inputs')
    for ax, label, series in zip(axes, ('F (N)', 'τ1 (N·m)', 'τ2 (N·m)', 'τ3 (N·m)'),
                                 rec.wrench.T):
        _plot(ax, rec.t, series, 'C0', lw=0.8)
        ax.set_ylabel(label)
    t, voltage = _finite(rec.t, rec.voltage)
    axes[4].fill_between(t, voltage.min(axis=1), voltage.max(axis=1), color='C0', alpha=0.3,
                         lw=0, label='rotors 1–4, min to max')
    axes[4].plot(t, voltage.mean(axis=1), 'C0', lw=0.8, label='mean')
    axes[4].set_ylabel('voltage (V)')
    axes[4].legend(loc='upper right', ncol=2, fontsize='small')
    return fig


def sliding_surfaces(rec: Recording) -> plt.Figure:
    """Fig. 7: the sliding surfaces of eq. (7)."""
    fig, axes = _grid(6, 'Sliding surfaces, eq. (7)')
    for ax, label, series in zip(axes, ('s_x', 's_y', 's_z', 's_θ', 's_φ', 's_ψ'),
                                 rec.surface.T):
        _plot(ax, rec.t, series, 'C0', lw=0.8)
        ax.axhline(0.0, color='k', lw=0.5)
        ax.set_ylabel(label)
    return fig


def tracking_errors(rec: Recording) -> plt.Figure:
    """Fig. 8: tracking errors e1, e3, e5, e11 of eq. (6), and the 3D error."""
    fig, axes = _grid(5, 'Tracking errors, eq. (6)')
    errors = np.column_stack([rec.position - rec.ref_position, rec.yaw_error, rec.error])
    labels = ('e1 = x − x_d (m)', 'e3 = y − y_d (m)', 'e5 = z − z_d (m)', 'e11 = ψ − ψ_d (rad)',
              '|p − p_d| (m)')
    for ax, label, series in zip(axes, labels, errors.T):
        _plot(ax, rec.t, series, 'C3', lw=0.8)
        ax.set_ylabel(label, fontsize='small')
    return fig


FIGURES = {'tracking': tracking, 'path_3d': path_3d, 'control_inputs': control_inputs,
           'sliding_surfaces': sliding_surfaces, 'tracking_errors': tracking_errors}


def figures(rec: Recording) -> dict[str, plt.Figure]:
    """Every figure of a run, by name, each signal drawn at its own finite samples (a diverged
    run's NaNs end its lines); the caller closes them."""
    with np.errstate(invalid='ignore'):
        return {name: draw(rec) for name, draw in FIGURES.items()}


def write_plots(rec: Recording, folder: Path) -> list[Path]:
    """Every figure as folder/<name>.png."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figures(rec).items():
        paths.append(folder / f'{name}.png')
        _save(fig, paths[-1])
    return paths


def error_overlay(recordings: dict[str, Recording], impulses: list[float], title: str,
                  path: Path) -> None:
    """``./quad compare``: the 3D error of each controller over the whole run and, per impulse,
    from 0.5 s before it to 3 s after."""
    fig, axes = plt.subplots(1, 1 + len(impulses), figsize=(9 + 4 * len(impulses), 4),
                             squeeze=False)
    fig.suptitle(title)
    windows = [(-np.inf, np.inf)] + [(t - 0.5, t + 3.0) for t in impulses]
    for ax, (start, end) in zip(axes[0], windows):
        for name, rec in recordings.items():
            keep = (rec.t >= start) & (rec.t <= end)
            step = max(1, int(keep.sum()) // MAX_POINTS)
            ax.plot(rec.t[keep][::step], rec.error[keep][::step], lw=1.0, label=name)
        ax.set_xlabel('t (s)')
        ax.set_ylabel('3D error (m)')
        ax.set_yscale('log')  # errors from sensor noise (mm) to divergence (m) on one axis
        ax.set_ylim(bottom=1e-4)
        ax.grid(alpha=0.3, which='both')
        if np.isfinite(start):
            ax.set_title(f'impulse at {start + 0.5:g} s')
    axes[0, 0].legend(fontsize=8)
    _save(fig, path)


def replay_voltages(csv_path: Path, path: Path) -> None:
    """``quad replay``: recorded and replayed motor voltages, and their difference."""
    data = np.genfromtxt(csv_path, delimiter=',', names=True)
    t = data['t']
    fig, axes = _grid(5, 'Recorded and replayed motor commands')
    for i, ax in enumerate(axes[:4], start=1):
        ax.plot(t, data[f'recorded_v{i}'], 'k', lw=1.2, label='recorded')
        ax.plot(t, data[f'replayed_v{i}'], 'C1--', lw=1.0, label='replayed')
        ax.set_ylabel(f'V{i} (V)')
    axes[0].legend(loc='upper right')
    diff = np.column_stack([data[f'replayed_v{i}'] - data[f'recorded_v{i}'] for i in range(1, 5)])
    axes[4].plot(t, diff, lw=0.8)
    axes[4].set_ylabel('replayed − recorded (V)')
    _save(fig, path)
