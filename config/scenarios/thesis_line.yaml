# Thesis Section 3.5.3, straight-line tracking, simulation in model mode.
# Start (30 cm, 0, 0); reference (Vx t, Vy t, pi/4) with Vx = Vy = 10 cm/s (erratum 2: the
# printed "10 m/s" is implausible for a 78 kg robot), i.e. 0.1 sqrt(2) = 0.14142 m/s at 45 deg.
# Model mode (erratum 3): no actuator limits, truth feedback.
# Truth, not the fused default: the thesis's Chapter 3 simulations assumed a known state.
name: thesis_line
description: "3.5.3 line at Vx = Vy = 0.1 m/s from (0.3, 0, 0), model mode"
seed: 0
duration_s: 20.0
initial_pose: [0.3, 0.0, 0.0]
transient_s: 5.0
trajectory:
  type: line
  start: [0.0, 0.0]
  speed_mps: 0.1414214                  # |(0.1, 0.1)| m/s
  direction_rad: 0.7853982              # pi/4
  heading_rad: 0.7853982                # pi/4
# The thesis simulates these with the non-adaptive law (3.38), at its 1 kHz ISR gains (3.5.1).
controller: {type: backstepping, rate_hz: 1000, k: [278.57, 148.5, 37.5], kp: [1.43, 1.5, 2.5], feedback: truth, saturation: false}
