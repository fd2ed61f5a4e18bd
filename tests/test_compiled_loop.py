"""The headless runner's compiled loop (quad_tools.compiled_loop) flies the plain steps of a
flight as the per-step loop does: the same metrics to the bit and the same changes of flight
state at the same steps, for one vehicle and for a batch on all cores, with operator commands,
two mission epochs and a landing the land detector ends."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from quad_sim.plant import PARALLEL_FROM
from quad_smc.flight import FlightPlan, OperatorCommand
from quad_tools import runner, sampling
from quad_tools.runner import onboard_for, prepare
from quad_tools.scenario import load_scenario

COMMANDS = (('arm', 0.2), ('takeoff', 0.4), ('start_mission', 3.0), ('hold', 4.5),
            ('start_mission', 5.0), ('land', 6.0))


def whole_flight(controller: str):
    """``pelican_takeoff_mocap_loss`` on ground truth, from the ground through two mission
    epochs and a hold to a landing, with ``controller``."""
    sc, _ = load_scenario('pelican_takeoff_mocap_loss')
    plan = FlightPlan('disarmed', tuple(OperatorCommand(t, c) for c, t in COMMANDS))
    sensing = dataclasses.replace(sc.sensing, mode='ideal')
    return prepare(dataclasses.replace(sc, controller=controller, flight_plan=plan,
                                       sensing=sensing, duration_s=12.0))


def flown(setup, fleet, compiled: bool, monkeypatch) -> tuple:
    """The metrics of a headless run, and the changes of flight state its onboard stack
    logged."""
    built = []
    monkeypatch.setattr(runner, 'onboard_for',
                        lambda s, n: built.append(onboard_for(s, n)) or built[0])
    metrics, _ = runner.simulate(setup, fleet, compiled=compiled)
    return metrics, built[0].flight.events


@pytest.mark.parametrize('controller', ['pelican_robust', 'pelican_pid'])
@pytest.mark.parametrize('n', [1, PARALLEL_FROM + 6])
def test_compiled_loop_flies_the_plain_steps_as_the_per_step_loop(controller: str, n: int,
                                                                    monkeypatch):
    setup = whole_flight(controller)
    draws = sampling.draw(setup.scenario.uncertainty, PARALLEL_FROM + 6, seed=3)
    fleet = [d.apply(setup.nominal) for d in draws[-n:]]
    (fast, fast_events), (slow, slow_events) = (flown(setup, fleet, c, monkeypatch)
                                                for c in (True, False))
    for name in ('sum_sq', 'max_error', 'max_yaw_error', 'diverged'):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    assert fast.steps == slow.steps == 6000
    assert fast_events == slow_events
    landed = [e for e in fast_events if e.reason == 'landed']
    assert len(landed) == n, 'every vehicle lands and the land detector disarms it'
    assert not fast.diverged.any()
