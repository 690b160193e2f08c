# The tour-guide use case (thesis Chapter 1 motivation, Sections 2.3 and 3.5.7 put together):
# a loop past five exhibits inside the triangle of the three ZigBee readers of 2.3.3.6, with a
# 5-10 s stop at each, turning to face each exhibit during the move. At 0.2 m/s, 0.1 m/s^2
# and 0.5 rad/s the route takes 106.6 s; the run lasts 110 s. Real actuator limits, fused
# feedback: the robot does not know where it starts, finds itself by ZigBee (2.3.3.5) and runs
# on the EKF's estimate (the orchestrator adds the initialization's time to the run).
name: museum_tour
description: "A five-exhibit loop inside the reader triangle, 5-10 s at each exhibit"
seed: 3
duration_s: 110.0
initial_pose: [3.6, 4.0, 1.5707963]
transient_s: 5.0
trajectory:
  type: tour
  stops:
    - {pose: [2.0, 5.2, 3.1415927], dwell_s: 8.0}      # west exhibit, facing west
    - {pose: [3.3, 6.1, 1.5707963], dwell_s: 10.0}     # north exhibit, facing north
    - {pose: [4.2, 5.5, 0.0], dwell_s: 6.0}            # east exhibit, facing east
    - {pose: [4.3, 4.0, -1.5707963], dwell_s: 8.0}     # south-east exhibit, facing south
    - {pose: [3.6, 4.0, 1.5707963], dwell_s: 5.0}      # back at the entrance
  speed_limit_mps: 0.2
  accel_limit_mps2: 0.1
  yaw_rate_limit_radps: 0.5
controller: {type: adaptive, rate_hz: 100, feedback: fused, saturation: true, voltage_limit: 24.0}
zigbee:
  readers: [[0.47, 5.44, 0.75], [4.00, 6.80, 0.74], [4.73, 3.13, 0.74]]   # 2.3.3.6, m
  shadowing_db: 4.0
  rate_hz: 5
