# The platform of Table 3.1 (SI units), in ROS 2 --params-file form.
# The '/**' section applies to every node that declares these parameters.
/**:
  ros__parameters:
    wheel_radius: 0.0508        # r [m]
    base_radius: 0.26           # L [m]
    wheel_inertia: 0.00080477   # I_w [kg m^2]
    body_inertia: 7.02          # I_m [kg m^2]
    mass: 78.0                  # M [kg]
    viscous_friction: 0.025     # c [Nm s/rad]
    motor_gain: 0.015           # k [Nm/V] (k_0 of Table 3.1)
    coulomb_friction: 0.0       # f_c [Nm]
    coulomb_smoothing: 0.05     # [rad/s]
    arrangement_angle: 0.0      # delta [rad]
    voltage_limit: 24.0         # [V], 24 V brushless motors
    encoder_ppr: 300
    quadrature: 4
    gear_ratio: 20
    qep_bits: 18
    dac_bits: 12
    # tf frames: "" gives base_link and odom; a fleet's robot k gets "robot_k/" (robot_k/base_link).
    # "map" is the floor's and stays unprefixed.
    frame_prefix: ""
