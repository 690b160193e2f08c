# Thesis Section 3.5.4, circle tracking, simulation in model mode.
# Start at the origin; reference (3 cos t, 3 sin t, t): r_c = 3 m, omega_r = 1 rad/s (3 m/s!),
# omega_o = 0, heading theta_d = t as printed. 20 s is a little over three laps.
# Model mode (erratum 3): 3 m/s needs voltages far beyond any real driver, so no actuator
# limits, truth feedback.
# Truth, not the fused default: the thesis's Chapter 3 simulations assumed a known state.
name: thesis_circle
description: "3.5.4 circle r = 3 m at 1 rad/s, heading = t, model mode"
seed: 0
duration_s: 20.0
initial_pose: [0.0, 0.0, 0.0]
transient_s: 5.0
trajectory:
  type: circle
  center: [0.0, 0.0]
  radius: 3.0
  omega_radps: 1.0
  phase_rad: 0.0
  heading: time                         # theta_d = t
# The thesis simulates these with the non-adaptive law (3.38), at its 1 kHz ISR gains (3.5.1).
controller: {type: backstepping, rate_hz: 1000, k: [278.57, 148.5, 37.5], kp: [1.43, 1.5, 2.5], feedback: truth, saturation: false}
