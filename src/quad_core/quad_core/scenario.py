"""The part of a scenario file that every node reads, and reading just one's own sections.

A scenario (``config/scenarios/*.yaml``) is layered: ``quad_sim`` reads the plant's sections,
``quad_smc`` the controller's, and ``quad_tools`` the whole file, strictly. Each layer is a
dataclass; the full scenario inherits from them, so every key is declared once.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from quad_core import config
from quad_core.config import spec

T = TypeVar('T')


@dataclass(frozen=True, kw_only=True)
class ScenarioBase:
    """Keys shared by every layer."""

    airframe: str = spec()
    duration_s: float = spec(low=0.0, low_open=True, high=1e5, unit='s')
    control_rate_hz: float = spec(500.0, low=1.0, high=10000.0, unit='Hz')


#: Scenario keys that name another config file, and the folder a bare name is looked up in.
REFERENCES = {'airframe': 'airframes', 'controller': 'controllers'}


def check_references(scenario: ScenarioBase, path: str | Path) -> None:
    """Every file the scenario names exists; an error names the scenario file and the key."""
    for key, kind in REFERENCES.items():
        name = getattr(scenario, key, None)
        if name is None:
            continue
        try:
            config.resolve(name, kind)
        except config.ConfigError as exc:
            raise config.ConfigError(f'{path}: {key}: {exc}') from exc


def load_sections(cls: type[T], path: str | Path) -> T:
    """The keys of ``cls`` from a scenario file; the other layers' keys are left to them."""
    path = config.resolve(str(path), 'scenarios')
    data = config.load_yaml(path)
    if not isinstance(data, dict):
        raise config.ConfigError(f'{path}: must be a mapping, got {type(data).__name__}')
    own = {f.name for f in dataclasses.fields(cls)}
    scenario = config.parse(cls, {k: v for k, v in data.items() if k in own}, str(path))
    check_references(scenario, path)
    return scenario
