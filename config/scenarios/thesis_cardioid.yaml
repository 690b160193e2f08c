# Thesis Section 3.5.6, cardioid tracking, simulation in model mode.
# Start at the origin; reference (2 (1 + cos t) cos t, 2 (1 + cos t) sin t, pi/2) for
# t in [0, 2 pi] (erratum 4), i.e. scale 2 m, omega 1 rad/s (the printed cos(t)), one lap.
# The stray "omega_r = 2, x0 = 4, y0 = -0.09, kp = 0.0001, k = 22" printed with it are
# unexplained and ignored. The lap is only 6.28 s and the reference starts 4 m away, so the
# metrics skip a shorter transient (3 s) than the default.
# Model mode (erratum 3): no actuator limits, truth feedback.
# Truth, not the fused default: the thesis's Chapter 3 simulations assumed a known state.
name: thesis_cardioid
description: "3.5.6 cardioid, scale 2 m, one lap t in [0, 2 pi], heading pi/2, model mode"
seed: 0
duration_s: 6.2831853                   # 2 pi
initial_pose: [0.0, 0.0, 0.0]
transient_s: 3.0
trajectory:
  type: cardioid
  scale: 2.0
  omega_radps: 1.0
  heading_rad: 1.5707963                # pi/2
# The thesis simulates these with the non-adaptive law (3.38), at its 1 kHz ISR gains (3.5.1).
controller: {type: backstepping, rate_hz: 1000, k: [278.57, 148.5, 37.5], kp: [1.43, 1.5, 2.5], feedback: truth, saturation: false}
