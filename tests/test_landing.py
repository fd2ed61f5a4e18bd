"""Landing softly, and only on the ground: headless flights of the Pelican on both plants, ground
contact on, realistic sensing, for a commanded landing, a landing on dead reckoning after the
mocap is lost for good, and a geofence landing. Each touches down at most 0.3 m/s (the plant's
truth), the land detector disarms it on the ground, and report.json says how fast it touched
down."""

from __future__ import annotations

import numpy as np
import pytest

from quad_core.config import parse
from quad_smc.flight import STATES, FlightState
from quad_tools import report
from quad_tools.runner import prepare, simulate
from quad_tools.scenario import Scenario

#: The issue's bound on the true vertical speed at touchdown, m/s.
SOFT_M_S = 0.3
#: Arm, take off to 1 m, fly the mission: what every flight here starts with.
TAKEOFF = [{'t_s': 0.2, 'command': 'arm'}, {'t_s': 0.4, 'command': 'takeoff'},
           {'t_s': 3.5, 'command': 'start_mission'}]
BASE = {
    'airframe': 'pelican', 'controller': 'pelican_robust', 'ground_contact': True,
    'settle_s': 0.0, 'control_rate_hz': 500, 'start_on_reference': False,
    'start_position': [0.0, 0.0, 0.0],
    'trajectory': {'type': 'hover', 'position': [0.0, 0.0, 1.0]},
    'uncertainty': {'mass': 0.2, 'inertia': 0.1, 'c_tau': 0.1},
    'sensing': {'mode': 'realistic', 'seed': 0},
}
#: Per landing: the scenario's changes and the reason it lands for.
CASES = {
    'commanded': ({'duration_s': 10.0, 'flight_plan': {
        'initial_state': 'disarmed',
        'commands': [*TAKEOFF, {'t_s': 4.5, 'command': 'land'}]}}, 'land'),
    'mocap lost': ({'duration_s': 12.0, 'flight_plan': {
        'initial_state': 'disarmed', 'commands': TAKEOFF},
        'sensing': {'mode': 'realistic', 'seed': 0,
                    'mocap': {'dropouts': [{'start_s': 4.5, 'duration_s': 100.0}]}}},
        'pose lost'),
    # The mission climbs to 2 m through a ceiling at 1.5 m.
    'geofence': ({'duration_s': 12.0, 'trajectory': {'type': 'hover',
                                                      'position': [0.0, 0.0, 2.0]},
                  'flight_plan': {'initial_state': 'disarmed', 'commands': TAKEOFF},
                  'flight': {'geofence_max_m': [50.0, 50.0, 1.5]}}, 'geofence'),
}


def fly(plant: str, case: str):
    changes, _ = CASES[case]
    scenario = parse(Scenario, {**BASE, 'plant': plant, **changes}, f'{case}.yaml')
    setup = prepare(scenario)
    _, rec = simulate(setup, [scenario.true_params.apply(setup.nominal)], record=True)
    return setup, rec


@pytest.mark.parametrize('plant', ['rigid_body', 'paper'])
@pytest.mark.parametrize('case', list(CASES))
def test_a_landing_touches_down_softly_and_disarms_on_the_ground(plant, case):
    setup, rec = fly(plant, case)
    z, vz = rec.position[:, 2], rec.velocity[:, 2]
    landings = [e for e in rec.events if e.after == 'land']
    assert [e.reason for e in landings] == [CASES[case][1]]
    assert rec.events[-1].after == 'disarmed' and rec.events[-1].reason == 'landed'
    landed_at = np.searchsorted(rec.t, rec.events[-1].t)
    # On the ground when the motors stop, and at rest on it from first contact to the end.
    first_contact = np.flatnonzero((z <= 1e-6) & (rec.t > landings[0].t))[0]
    assert first_contact < landed_at
    assert np.all(z[first_contact:] <= 1e-6)
    disarmed = STATES.index(FlightState.DISARMED)
    assert np.all(rec.flight_state[landed_at + 1:] == disarmed)
    speed = report.build_report(setup, case, {}, rec, None)['touchdown_speed_m_s']
    assert speed is not None and speed == pytest.approx(abs(vz[first_contact - 1]))
    print(f'{plant}, {case}: touchdown {speed:.3f} m/s, landed {rec.events[-1].t:.3f} s')
    assert speed <= SOFT_M_S, f'{plant}, {case}: touched down at {speed:.3f} m/s'
