# A whole flight through the onboard stack's flight states and failsafes: the Pelican on the
# ground, disarmed, armed and taken off to 1 m by its operator, then flying its mission (a hover
# at 1 m) until the mocap goes dark for 2.5 s. The flight manager holds on the estimate once the
# pose is 0.1 s old, and lands once it is 2 s old; the pose returns during the descent, and the
# land detector stops the motors on the ground.
#
# Headless (`./quad sim`) and the node suite (`./quad fly`, lockstep) fly the same flight plan
# through the same `Onboard`, so both give the same flight-state sequence at the same steps
# (tests/test_one_stack.py). The flight settings are the defaults of README "Flight states".
airframe: pelican
controller: pelican_robust
plant: rigid_body
ground_contact: true
duration_s: 12.0
settle_s: 0.0
plant_step_s: 0.001
control_rate_hz: 500
start_on_reference: false
start_position: [0.0, 0.0, 0.0]
trajectory:
  type: hover
  position: [0.0, 0.0, 1.0]
uncertainty:
  mass: 0.2
  inertia: 0.1
  c_tau: 0.1
flight_plan:
  initial_state: disarmed
  commands:
    - {t_s: 0.2, command: arm}
    - {t_s: 0.4, command: takeoff}
    - {t_s: 3.5, command: start_mission}
sensing:
  mode: realistic
  seed: 0
  mocap:
    dropouts:
      - {start_s: 4.5, duration_s: 2.5}
