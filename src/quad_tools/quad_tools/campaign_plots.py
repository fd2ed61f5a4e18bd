"""PNG figures of a robustness campaign: error distributions and success against uncertainty."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quad_tools.campaign import Outcome  # noqa: E402
from quad_tools.campaign_config import SuccessBounds  # noqa: E402

#: Axis labels of the swept dimensions.
LABELS = {'mass': 'mass factor', 'inertia': 'inertia factor', 'c_tau': 'c_τ factor',
          'drag': 'drag factor', 'thrust_coefficient': 'k_f factor', 'kv': 'KV factor',
          'motor_time_constant': 'motor lag factor', 'impulse_peak_n': 'impulse peak (N)',
          'impulse_t_s': 'impulse start (s)', 'noise_scale': 'sensor noise factor',
          'mocap_latency_s': 'mocap latency (s)'}


def _save(fig: plt.Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def error_histogram(outcomes: dict[str, Outcome], bounds: SuccessBounds, path: Path) -> None:
    """Max error after settle per controller, log-spaced bins; diverged samples counted in
    the legend, since their error has no finite value worth binning."""
    fig, ax = plt.subplots(figsize=(9, 4.5))
    finite = np.concatenate([o.max_error[~o.diverged & np.isfinite(o.max_error)]
                             for o in outcomes.values()])
    low = max(float(finite.min()) if finite.size else 1e-4, 1e-6)
    high = max(float(finite.max()) if finite.size else 1.0, bounds.max_error_m) * 1.5
    edges = np.logspace(math.log10(low), math.log10(high), 40)
    for name, o in outcomes.items():
        keep = ~o.diverged & np.isfinite(o.max_error)
        ax.hist(o.max_error[keep], bins=edges, histtype='step', lw=1.5,
                label=f'{name} ({int(o.diverged.sum())} of {len(o.rmse)} diverged)')
    ax.axvline(bounds.max_error_m, color='k', ls='--', lw=1, label='success bound')
    ax.set_xscale('log')
    ax.set_xlabel('maximum 3D error after settle (m)')
    ax.set_ylabel('samples')
    ax.set_title('Error distribution')
    ax.legend(fontsize=8)
    _save(fig, path)


def success_vs_uncertainty(summary: dict[str, Any], path: Path) -> None:
    """Success rate per bin of each swept dimension, one panel per dimension."""
    controllers = summary['controllers']
    keys = list(next(iter(controllers.values()))['success_vs'])
    cols = min(3, max(len(keys), 1))
    rows = max(1, math.ceil(len(keys) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    for ax, key in zip(axes.flat, keys):
        for name, c in controllers.items():
            curve = c['success_vs'][key]
            edges = np.array(curve['edges'])
            rate = np.array([np.nan if r is None else r for r in curve['success_rate']])
            ax.plot(0.5 * (edges[1:] + edges[:-1]), 100 * rate, 'o-', ms=3, label=name)
        ax.set_xlabel(LABELS.get(key, key))
        ax.set_ylabel('success (%)')
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis('off')
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(f"Success against uncertainty ({summary['campaign']})")
    _save(fig, path)
