# Schema example (the project's reference scenario file): the first three via points of the
# random-destination experiment of thesis Section 3.5.7, at its 20 cm/s speed limit. Fused feedback
# (the default): the run starts with the ZigBee pose initialization (2.3.3.5); --set
# controller.feedback=odom runs on dead reckoning from the known start, as the thesis's experiments did.
name: via_points_example
seed: 7
duration_s: 60
initial_pose: [4.0, 5.0, 1.5708]        # m, m, rad (true start; the sim's)
transient_s: 5.0                        # optional: metrics ignore the first transient_s seconds (default 5)
trajectory:
  type: waypoints                       # regulation | line | circle | ellipse | cardioid | waypoints | tour
  waypoints: [[3.5, 5.8], [3.0, 6.8], [3.5, 7.5]]   # m
  speed_limit_mps: 0.2
  accel_limit_mps2: 0.1
  heading_rad: 1.5708                   # fixed heading; omit to keep the start heading
plant: {k: 0.015, mass: 78.0, inertia: 7.02, c: 0.025, coulomb: 0.0, floor_mu: 0.8}   # true plant; omitted = nominal
controller: {type: adaptive, rate_hz: 100, feedback: fused}   # type adaptive|backstepping|kinematic; feedback odom|fused|truth
zigbee:
  readers: [[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]]   # m
  shadowing_db: 4.0
  rate_hz: 5
