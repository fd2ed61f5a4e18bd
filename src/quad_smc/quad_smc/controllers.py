"""Controller files (``config/controllers/*.yaml``) as a union tagged by ``type:``, and the one
factory that builds any of them behind the :class:`quad_core.types.Controller` protocol.

``type: smc`` (the default, so the paper's presets need no tag) is the paper's law; ``pid`` the
PX4-style cascade of :mod:`quad_smc.pid`; ``se3`` RotorPy's geometric controller through
:mod:`quad_smc.se3`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from quad_core import config
from quad_core.airframe import Airframe
from quad_core.types import Controller
from quad_smc.controller import SmcPreset, build_smc
from quad_smc.gains import Uncertainty
from quad_smc.pid import PidConfig, build_pid
from quad_smc.se3 import Se3Config, build_se3

ControllerConfig = SmcPreset | PidConfig | Se3Config
#: The ``type:`` tag of a controller file and the dataclass it selects.
KINDS: dict[str, type] = {'smc': SmcPreset, 'pid': PidConfig, 'se3': Se3Config}


def load_controller(name_or_path: str | Path) -> ControllerConfig:
    """Load ``config/controllers/<name>.yaml`` or a path, dispatching on its ``type`` key."""
    path = config.resolve(str(name_or_path), 'controllers')
    data = config.load_yaml(path)
    if not isinstance(data, Mapping):
        raise config.ConfigError(f'{path}: must be a mapping, got {type(data).__name__}')
    kind = data.get('type', 'smc')
    if kind not in KINDS:
        raise config.ConfigError(f"{path}: type: must be one of {', '.join(KINDS)}, "
                                 f'got {kind!r}')
    body = {k: v for k, v in data.items() if k != 'type'}
    return config.parse(KINDS[kind], body, str(path))


def build_controller(cfg: ControllerConfig, nominal: Airframe, uncertainty: Uncertainty,
                     v_bar: np.ndarray, a_bar: np.ndarray, max_step_s: float) -> Controller:
    """The controller for the nominal airframe; v̄, ā (per axis) feed the SMC's eq. (13), and
    a step longer than ``max_step_s`` is a gap (:func:`quad_core.jit.control_dt`)."""
    if isinstance(cfg, SmcPreset):
        return build_smc(cfg, nominal, uncertainty, v_bar, a_bar, max_step_s)
    if isinstance(cfg, PidConfig):
        return build_pid(cfg, nominal, max_step_s)
    if isinstance(cfg, Se3Config):
        return build_se3(cfg, nominal)
    raise TypeError(f'not a controller config: {cfg!r}')
