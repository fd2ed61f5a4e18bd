# The fault matrix (`./quad faults`, quad_tools/faults.py), as PX4's failure injection: each row
# injects one fault into the base flight below and says what must hold. Headless, a row flies
# the onboard stack (estimator, flight manager, failsafes, controller) through the headless
# runner, its mocap carried as the node suite carries it over UDP: a Vicon datagram per frame
# through the bridge's receiver (frame stamps) and conditioner. Rows with `kill` fly the node
# suite and run only with --suite.
#
# A row's `faults` are scenario keys laid over the base (sensing.faults: SensorFault of
# quad_sim/sensors.py; sensing.mocap.dropouts; propulsion_faults: PropulsionFault of
# quad_sim/plant.py); `link` is a fault of the UDP stream itself. Every row also checks that each
# motor command was finite and within [0, V_max], and that nothing crashed.
#
# The bounds: a hold within 2 x flight.pose_timeout_s (0.1 s) of the pose's last frame; a
# touchdown at most 0.3 m/s (issue 10); a genuine pose through the UDP path again by the 5th
# genuine frame after the last bad one (2 x reacquire_poses - 1, README "Trust in the mocap
# stream"); on track: within 0.1 m of the reference (a hover's error is millimetres).
kill_at: 0.3
scenario:
  airframe: pelican
  controller: pelican_robust
  plant: rigid_body
  ground_contact: true
  duration_s: 6.0
  settle_s: 0.0
  plant_step_s: 0.001
  control_rate_hz: 500
  start_on_reference: true
  trajectory:
    type: hover
    position: [0.0, 0.0, 1.0]
  uncertainty:
    mass: 0.2
    inertia: 0.1
    c_tau: 0.1
  sensing:
    mode: realistic
    seed: 0
rows:
  # --- mocap loss ------------------------------------------------------------------------------
  - name: mocap freeze
    injects: from 2 s on, the mocap repeats its last frame bit for bit (Tracker's lost object)
    faults:
      duration_s: 12.0  # room to land: hold, land after land_timeout_s (2 s), descend
      sensing: {faults: [{sensor: mocap, kind: freeze, start_s: 2.0, duration_s: 100.0}]}
    must: {hold_within_pose_timeouts: 2.0, lands: true, touchdown_max_m_s: 0.3}
  - name: mocap dropout 0.5 s
    injects: no mocap frames for 0.5 s from 2 s (past pose_timeout_s, short of land_timeout_s)
    faults:
      sensing: {mocap: {dropouts: [{start_s: 2.0, duration_s: 0.5}]}}
    must: {hold_within_pose_timeouts: 2.0, lands: false, max_error_m: 0.1,
           pose_back_within: 5}
  - name: mocap lost
    injects: no mocap frames from 2 s on
    faults:
      duration_s: 12.0
      sensing: {mocap: {dropouts: [{start_s: 2.0, duration_s: 100.0}]}}
    must: {hold_within_pose_timeouts: 2.0, lands: true, touchdown_max_m_s: 0.3}
  # --- lies in the mocap stream ----------------------------------------------------------------
  - name: future-stamped pose
    injects: one frame at 2 s stamped 1 h ahead (its frame number 360 000 ahead)
    faults:
      sensing: {faults: [{sensor: mocap, start_s: 2.0, duration_s: 0.01, stamp_s: 3600.0}]}
    must: {stays_in_mission: true, max_error_m: 0.1, pose_back_within: 5}
  - name: 100 m jump
    injects: one frame at 2 s 100 m off in x
    faults:
      sensing: {faults: [{sensor: mocap, start_s: 2.0, duration_s: 0.01,
                          position_m: [100.0, 0.0, 0.0]}]}
    must: {stays_in_mission: true, max_error_m: 0.1, pose_back_within: 5}
  - name: 1e300 m pose
    injects: one frame at 2 s at x = 1e300 m
    faults:
      sensing: {faults: [{sensor: mocap, start_s: 2.0, duration_s: 0.01,
                          position_m: [1.0e300, 0.0, 0.0]}]}
    must: {stays_in_mission: true, max_error_m: 0.1, pose_back_within: 5}
  - name: bad first pose
    injects: the first frame 50 m off in x (in range, so it starts the bridge's track)
    faults:
      sensing: {faults: [{sensor: mocap, start_s: 0.0, duration_s: 0.01,
                          position_m: [50.0, 0.0, 0.0]}]}
    must: {stays_in_mission: true, max_error_m: 0.1, pose_back_within: 5}
  - name: Vicon restart
    injects: from 2 s on, the frame numbers start again from 0 (Tracker restarted)
    link: {kind: restart, start_s: 2.0, duration_s: 100.0}
    must: {stays_in_mission: true, max_error_m: 0.1, pose_back_within: 5}
  - name: garbage flood
    injects: for 1 s from 2 s, 20 datagrams of random bytes before each frame, from the genuine sender
    link: {kind: garbage, start_s: 2.0, duration_s: 1.0, per_frame: 20}
    must: {stays_in_mission: true, max_error_m: 0.1, pose_back_within: 5}
  - name: body-name flood
    injects: for 1 s from 2 s, 12 objects of new names in each frame, from the genuine sender
    link: {kind: names, start_s: 2.0, duration_s: 1.0, per_frame: 12}
    must: {stays_in_mission: true, max_error_m: 0.1, pose_back_within: 5}
  - name: refused sender
    injects: for 1 s from 2 s, 10 spoofed frames (1 m off, numbered ahead) before each frame, from a sender not on udp.allow
    link: {kind: refused, start_s: 2.0, duration_s: 1.0, per_frame: 10}
    must: {stays_in_mission: true, max_error_m: 0.1, pose_back_within: 5}
  # --- IMU -------------------------------------------------------------------------------------
  - name: IMU spike
    injects: one IMU sample at 2 s off by 100 m/s² (z) and 10 rad/s (x), within the ADIS16448's full scale
    faults:
      sensing: {faults: [{sensor: imu, start_s: 2.0, duration_s: 0.002,
                          accel_m_s2: [0.0, 0.0, 100.0], gyro_rad_s: [10.0, 0.0, 0.0]}]}
    must: {stays_in_mission: true, max_error_m: 0.1}
  - name: stuck IMU
    injects: for 2 s from 2 s, the IMU repeats its sample bit for bit
    faults:
      sensing: {faults: [{sensor: imu, kind: freeze, start_s: 2.0, duration_s: 2.0}]}
    must: {stays_in_mission: true, max_error_m: 0.1}
  - name: gyro bias step
    injects: from 2 s on, the gyro reads 0.05 rad/s (2.9 °/s) high on every axis
    faults:
      sensing: {faults: [{sensor: imu, start_s: 2.0, duration_s: 100.0,
                          gyro_rad_s: [0.05, 0.05, 0.05]}]}
    must: {stays_in_mission: true, max_error_m: 0.1}
  # --- propulsion ------------------------------------------------------------------------------
  - name: one motor at 70 %
    injects: from 2 s on, rotor 1 gives 70 % of its thrust and drag torque
    faults:
      propulsion_faults: [{t_s: 2.0, rotor_efficiency: [0.7, 1.0, 1.0, 1.0]}]
    must: {stays_in_mission: true, max_error_m: 0.1}
  - name: battery sag to 10 V
    injects: from 2 s on, the battery gives at most 10 V (11.1 V full)
    faults:
      propulsion_faults: [{t_s: 2.0, voltage_max_v: 10.0}]
    must: {stays_in_mission: true, max_error_m: 0.1}
  # --- the node suite (--suite only) ----------------------------------------------------------
  - name: garbage flood (UDP)
    injects: real datagrams of random bytes to the bridge node, bursts of 20 10 ms apart for 1 s from 2 s, from the simulator's address
    udp: true
    link: {kind: garbage, start_s: 2.0, duration_s: 1.0, per_frame: 20}
    must: {outcome: completed, max_error_m: 0.1, every_pose_relayed: true}
  - name: refused sender (UDP)
    injects: real spoofed frames (numbered 2^31, 1 m off) to the bridge node from 127.0.0.2, not on udp.allow, bursts of 10 10 ms apart for 1 s from 2 s
    udp: true
    link: {kind: refused, start_s: 2.0, duration_s: 1.0, per_frame: 10}
    must: {outcome: completed, max_error_m: 0.1, every_pose_relayed: true}
  - name: controller killed
    injects: quad_smc killed (SIGKILL) at 30 % of the flight
    kill: quad_smc
    must: {outcome: controller lost, bag_read: true}
  - name: recorder killed
    injects: the recorder killed (SIGKILL) at 30 % of the flight
    kill: recorder
    must: {outcome: recorder lost, bag_repaired: true, bag_read: true}
