# Two tour guides on the museum floor of museum_tour, sharing its three ZigBee readers: robot 1
# runs museum_tour's loop from the entrance; robot 2 starts at the east exhibit and runs the same
# loop from there (its stops rotated), so the two are never at the same exhibit. Each finds itself
# by ZigBee (2.3.3.5) and runs on its own EKF, fed its own tag's readings. Run it with
# ./omniguide scenario run museum_fleet --out runs/fleet (README: A fleet).
name: museum_fleet
description: "Two guides on museum_tour's loop, robot 2 starting at the east exhibit"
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
robots:
  - {}                                                  # robot 1: the scenario as it is (seed 3)
  - initial_pose: [4.2, 5.5, 3.1415927]                 # robot 2 (seed 4): at the east exhibit, facing
                                                        # into the room (its initialization move goes west)
    trajectory:
      type: tour
      stops:
        - {pose: [4.3, 4.0, -1.5707963], dwell_s: 8.0}
        - {pose: [3.6, 4.0, 1.5707963], dwell_s: 5.0}
        - {pose: [2.0, 5.2, 3.1415927], dwell_s: 8.0}
        - {pose: [3.3, 6.1, 1.5707963], dwell_s: 10.0}
        - {pose: [4.2, 5.5, 0.0], dwell_s: 6.0}
      speed_limit_mps: 0.2
      accel_limit_mps2: 0.1
      yaw_rate_limit_radps: 0.5
