# omniguide_fpga_bridge bridge: the SoPC of Chapter 4 (QEP counters, glitch filter, DAC, watchdog,
# the lwIP register socket). Robot geometry and encoder resolution come from config/robot.yaml.
bridge:
  ros__parameters:
    control_rate_hz: 100.0      # one QEP latch per control period
    initial_pose: [0.0, 0.0, 0.0]   # dead-reckoning start in odom [m, m, rad]
    dead_reckoning: rk2         # rk2 (2.14) | rk4
    velocity_window: 2          # samples in the QEP velocity estimate
    watchdog_timeout_ms: 100    # DAC -> 0 V when /wheel_cmd is silent this long
    sim_timeout_s: 2.0          # flag (FAULT_FLAGS.SIM_TIMEOUT, /diagnostics) a simulator silent this long [wall s]; a lockstep sim re-sends after 1 s
    time_jump_back_s: 1.0       # a /sim/wheel_states stamp this much older than the last: time restarted, start over
    # Wheel slip (FAULT_FLAGS.WHEEL_SLIP, /diagnostics wheel_slip; not latched), omniguide_core.platform.wheel_slip:
    slip_window_s: 0.05         # a wheel's speed is compared with where a rolling robot would be after this long
    slip_accel_margin: 20.0     # [rad/s^2] beyond rolling: 24 V gives a rolling robot's wheels at most 6.2, a free wheel 447
    slip_residual: 0.25         # [rad/s] of wheel speed no rigid motion explains (one wheel off by 0.5)
    slip_confirm_s: 0.03        # evidence this long starts a slip; none this long ends it
    slip_residual_confirm_s: 0.3   # the residual alone: longer than the frozen-encoder detector's 0.2 s
    position_variance_per_metre: 1.0e-4    # odometry covariance growth: x and y [m^2 per m travelled]
    heading_variance_per_metre: 1.0e-4     # [rad^2 per m travelled]
    heading_variance_per_radian: 1.0e-3    # [rad^2 per rad turned]
    # The encoder chain's imperfections (omniguide_core.sopc.encoder_errors); these are ideal, the
    # scenario's plant.profile (thesis_hall) replaces them per run.
    encoder_noise_counts: 0.0   # edge jitter of a reading [counts, std]
    encoder_max_rate_hz: 0.0    # counts/s beyond which counts are lost; 0 = none lost
    seed: 0                     # the jitter's draws (the run's seed)
    tcp_enabled: true
    tcp_host: 127.0.0.1         # the register socket binds to loopback unless configured otherwise
    tcp_port: 0                 # 0 = an ephemeral port (logged and shown on /diagnostics)
    tcp_allow: ["127.0.0.1"]    # clients served (IPv4 addresses or networks, "0.0.0.0/0" = any); others are
                                # closed at accept and counted (/diagnostics tcp_refused_clients)
