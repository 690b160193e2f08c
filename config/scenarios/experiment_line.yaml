# Thesis Section 3.5.7, straight-line experiment (Table 3.2: mean error 8.874 cm, std 4.223 cm).
# Start (250 cm, 100 cm, pi/2); reference (V t cos 45deg, V t sin 45deg, pi/4), V = 20 cm/s;
# 4900 samples at 10 ms -> 49 s. Real actuator limits (24 V), fused feedback: the robot first
# finds itself by ZigBee (2.3.3.5; initial_pose is the true start, the simulator's only). Table 3.2
# ran on dead reckoning from a known start: reproduce it with --set controller.feedback=odom.
name: experiment_line
description: "3.5.7 line experiment: V = 0.2 m/s at 45 deg from the origin, start (2.5, 1.0, pi/2)"
seed: 1
duration_s: 49.0
initial_pose: [2.5, 1.0, 1.5707963]
transient_s: 15.0   # the catch-up from (2.5, 1.0) to the moving reference takes ~12 s at 24 V (see README)
trajectory:
  type: line
  start: [0.0, 0.0]
  speed_mps: 0.2
  direction_rad: 0.7853982              # 45 deg
  heading_rad: 0.7853982                # pi/4
controller: {type: adaptive, rate_hz: 100, feedback: fused, saturation: true, voltage_limit: 24.0}
zigbee:
  readers: [[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]]   # 2.3.3.6, m
  shadowing_db: 4.0
  rate_hz: 5
