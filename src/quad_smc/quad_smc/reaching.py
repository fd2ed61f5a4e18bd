"""Reaching laws: the switching term subtracted from the nominal controller in eq. (11).

The paper uses β·sign(s). Errata item 7 (docs/errata.md) adds the standard alternatives,
selectable per preset.
"""

from __future__ import annotations

import math

from quad_core.jit import inlined

SIGN, SAT, TANH, PROPORTIONAL, SUPER_TWISTING = range(5)
LAWS = {'sign': SIGN, 'sat': SAT, 'tanh': TANH, 'proportional': PROPORTIONAL,
        'super_twisting': SUPER_TWISTING}


@inlined
def sign(s: float) -> float:
    """sign(s), with sign(0) = 0."""
    return (s > 0.0) - (s < 0.0)


@inlined
def switching_term(s: float, beta: float, law: int, shape: float, integral: float) -> float:
    """The term u_sw with F = F̂ − u_sw, eq. (11).

    - sign: β·sign(s), the paper's law;
    - sat and tanh: β·sat(s/Φ) and β·tanh(s/Φ), boundary layer Φ = ``shape`` (ref. [12]);
    - proportional: β·sign(s) + k·s with k = ``shape`` (constant + proportional rate);
    - super_twisting: α·√|s|·sign(s) + w, α = ``shape``, where ``integral`` is w, ẇ = β·sign(s).
    """
    if law == SIGN:
        return beta * sign(s)
    if law == SAT:
        return beta * min(1.0, max(-1.0, s / shape))
    if law == TANH:
        return beta * math.tanh(s / shape)
    if law == PROPORTIONAL:
        return beta * sign(s) + shape * s
    return shape * math.sqrt(abs(s)) * sign(s) + integral
