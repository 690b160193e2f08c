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
    position_variance_per_metre: 1.0e-4    # odometry covariance growth: x and y [m^2 per m travelled]
    heading_variance_per_metre: 1.0e-4     # [rad^2 per m travelled]
    heading_variance_per_radian: 1.0e-3    # [rad^2 per rad turned]
    tcp_enabled: true
    tcp_host: 127.0.0.1         # the register socket binds to loopback unless configured otherwise
    tcp_port: 0                 # 0 = an ephemeral port (logged and shown on /diagnostics)
