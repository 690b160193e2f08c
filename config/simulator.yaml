# omniguide_sim simulator (ros2 run omniguide_sim simulator --ros-args --params-file config/simulator.yaml)
# The robot's TRUE plant parameters come from config/robot.yaml's '/**' section, overridden per
# scenario (plant: ...) by the orchestrator.
simulator:
  ros__parameters:
    physics_rate_hz: 1000.0     # PyBullet step [Hz]
    control_rate_hz: 100.0      # wheel states / ground truth / clock published once per control period
    mode: lockstep              # lockstep | realtime
    real_time_factor: 1.0       # realtime mode only
    floor_mu: 0.8               # wheel-floor friction coefficient
    brake_torque_nm: 0.5        # holding torque of each wheel's fail-safe brake [Nm], applied on a bridge watchdog trip
    initial_pose: [0.0, 0.0, 0.0]   # [m, m, rad]
    duration_s: 0.0             # 0 = run until stopped
    lockstep_resend_s: 1.0      # re-publish period k if unanswered (wall seconds): only a first message lost to discovery needs it
    lockstep_timeout_s: 2.0     # then apply 0 V and count a missed period (the first period waits up to 30 s: start-up)
    command_timeout_s: 0.5      # realtime: no /sim/motor_voltage this long (wall s; the bridge is dead) -> 0 V and the brakes, counted
    autostart: true             # false = wait for ~/start (std_srvs/Trigger)
    start_delay_s: 0.5
    gui: false
    slip_bursts: [0.0]          # [t_start, t_end, mu, ...] triples; [0.0] = none
    # Lockstep backpressure: do not publish a period while the bag recorder's /recorder/progress
    # (the last /clock it wrote) is more than this much simulated time behind, so a busy machine
    # slows the run instead of losing bag messages. 0 = run without a recorder (the orchestrator
    # sets 0.5 when it records).
    recorder_max_lag_s: 0.0
    # The platform's imperfections (omniguide_core.platform.imperfections): the numbers of four
    # particular wheels, motors and mountings, per wheel in the order of (3.9). These are the
    # ideal platform; the scenario's plant.profile (thesis_hall) replaces them per run with one
    # drawn robot, and a real robot's measured values would go here the same way.
    wheel_radius_error: [0.0, 0.0, 0.0, 0.0]        # effective radius r_i = r (1 + e_i)
    motor_gain_error: [0.0, 0.0, 0.0, 0.0]          # k_i = k (1 + e_i)
    motor_viscous_error: [0.0, 0.0, 0.0, 0.0]       # c_i = c (1 + e_i)
    motor_coulomb_nm: [0.0, 0.0, 0.0, 0.0]          # added to f_c [Nm]
    wheel_mount_angle_error: [0.0, 0.0, 0.0, 0.0]   # the wheel moved about the centre [rad]
    wheel_mount_radius_error: [0.0, 0.0, 0.0, 0.0]  # the wheel moved radially [m]
    wheel_axle_yaw_error: [0.0, 0.0, 0.0, 0.0]      # its driving direction turned [rad]
    rolling_resistance: 0.0     # C_rr (x N_i)
    roller_friction: 0.0        # C_lat (x N_i), along the roller axis
    com_height_m: 0.0           # load transfer from the centre of mass's height [m]; 0 = loads M g / 4
    driver_dead_zone_v: 0.0     # the motor driver's dead zone [V]
    friction_patches: [0.0]     # [x_min, y_min, x_max, y_max, mu, ...] per patch, world frame [m]; [0.0] = none
