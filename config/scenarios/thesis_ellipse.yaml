# Thesis Section 3.5.5, ellipse tracking, simulation in model mode.
# Start at the origin; reference (2 cos 0.3t, 5 sin 0.3t, pi/2): r1 = 2 m, r2 = 5 m,
# omega_r = 0.3 rad/s, omega_o = 0. One lap is 2 pi / 0.3 = 20.94 s; we run 21 s.
# Model mode (erratum 3): no actuator limits, truth feedback.
# Truth, not the fused default: the thesis's Chapter 3 simulations assumed a known state.
name: thesis_ellipse
description: "3.5.5 ellipse 2 m x 5 m at 0.3 rad/s, heading pi/2, model mode"
seed: 0
duration_s: 21.0
initial_pose: [0.0, 0.0, 0.0]
transient_s: 5.0
trajectory:
  type: ellipse
  center: [0.0, 0.0]
  radii: [2.0, 5.0]
  omega_radps: 0.3
  phase_rad: 0.0
  heading_rad: 1.5707963                # pi/2
# The thesis simulates these with the non-adaptive law (3.38), at its 1 kHz ISR gains (3.5.1).
controller: {type: backstepping, rate_hz: 1000, k: [278.57, 148.5, 37.5], kp: [1.43, 1.5, 2.5], feedback: truth, saturation: false}
