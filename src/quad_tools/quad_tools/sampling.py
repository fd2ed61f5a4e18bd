"""Monte Carlo parameter sets drawn from a scenario's uncertainty ranges."""

from __future__ import annotations

import itertools

import numpy as np

from quad_sim.scenario import TrueParams
from quad_smc.gains import Uncertainty

PARAMETERS = ('mass', 'inertia', 'drag', 'c_tau')


def draw(uncertainty: Uncertainty, samples: int, seed: int) -> list[TrueParams]:
    """``samples`` parameter sets: every corner of the ranges first, then uniform draws.

    "Stiffness ±10 %" is inertia and c_τ each ±10 %. Parameters with a zero range stay nominal.
    """
    spans = {name: getattr(uncertainty, name) for name in PARAMETERS}
    uncertain = [name for name, span in spans.items() if span > 0]
    corners = list(itertools.product((-1.0, 1.0), repeat=len(uncertain)))
    if samples < len(corners):
        raise ValueError(f'--samples: must be at least {len(corners)} to include every corner '
                         f'of the {len(uncertain)} uncertain parameters, got {samples}')
    rng = np.random.default_rng(seed)
    unit = np.vstack([np.array(corners).reshape(len(corners), len(uncertain)),
                      rng.uniform(-1.0, 1.0, (samples - len(corners), len(uncertain)))])
    return [TrueParams(**{name: 1.0 + u * spans[name] for name, u in zip(uncertain, row)})
            for row in unit]
