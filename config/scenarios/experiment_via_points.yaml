# Thesis Section 3.5.7, random-destination experiment (Table 3.3: mean error 9.248 cm, std 5.086 cm).
# Start (400 cm, 500 cm, pi/2); via points (350,580) (300,680) (350,750) (460,800) (360,850)
# (480,900) (400,1000) cm; speed <= 20 cm/s. The heading is held at the start heading.
# The thesis logged 5400 samples at 10 ms (54 s). Our C2 reference (quintic legs, via speeds
# chosen to minimise time, |v| <= 0.2 m/s and |a| <= 0.1 m/s^2 everywhere) needs 56.6 s for the
# 7.83 m route (a rest-to-rest profile would need 73.4 s), so we run 60 s: the route completes
# and the last 3.4 s hold the final pose. Real actuator limits, fused feedback: the robot first
# finds itself by ZigBee (2.3.3.5; initial_pose is the true start, the simulator's only). Table 3.3
# ran on dead reckoning from a known start: reproduce it with --set controller.feedback=odom.
name: experiment_via_points
description: "3.5.7 random-destination experiment through 7 via points at <= 0.2 m/s"
seed: 2
duration_s: 60.0
initial_pose: [4.0, 5.0, 1.5707963]
transient_s: 5.0
trajectory:
  type: waypoints
  waypoints: [[3.5, 5.8], [3.0, 6.8], [3.5, 7.5], [4.6, 8.0], [3.6, 8.5], [4.8, 9.0], [4.0, 10.0]]
  speed_limit_mps: 0.2
  accel_limit_mps2: 0.1
  heading_rad: 1.5707963                # pi/2, the start heading
controller: {type: adaptive, rate_hz: 100, feedback: fused, saturation: true, voltage_limit: 24.0}
zigbee:
  readers: [[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]]   # 2.3.3.6, m
  shadowing_db: 4.0
  rate_hz: 5
