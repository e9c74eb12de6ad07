# Jump controller of the 1-DOF platform (evrr_model.md §7). SI units: rad, rad/s, A, N m, s
# (stale_state_ms in ms). Table, ranges and meaning: evrr_control/controller/config.py
# (CONTROLLER_PARAM_SPECS). Use with config/platform_1dof.yaml (the shared 'model.*' knee).
# Defaults chosen by closed-loop simulation on the model's PlatformPlant (see
# tests/test_controller_closed_loop.py): positioning settles, the burst takes off, the knee is
# braked before the straight hard stop (-0.05 rad), the landing settles.
jump_controller:
  ros__parameters:
    # Start: a 'position' then a 'start' on /evrr/jump_command, or automatically.
    auto_start: false
    auto_start_delay: 1.0            # s held in READY before the automatic burst

    # Angles (0 = straight leg, negative = flexed).
    q2_0: -2.27                      # initial jump angle, 130 deg of flexion
    # The plant leaves the ground near -0.63 rad (the ground force reaches zero); after that the
    # light leg would whip into the straight hard stop within a few ms at 92 A. Ending the burst
    # at -0.65 rad costs < 1 mm of jump height and leaves 0.45 rad to brake (peak -0.2 rad).
    q2_takeoff_detect: -0.65         # 37 deg of flexion
    q2_flight: -1.0                  # 57 deg: knee bent for the landing
    q2_landing: -1.0
    q2_limit_min: -2.9               # fault beyond the hard stops (-2.8 / -0.05 rad):
    q2_limit_max: -0.02              # only a broken homing or a crash gets there

    # Current and speed.
    iq_limit_a: 92.0                 # the drive's current limit; every command clipped to it
    iq_peak: 92.0                    # burst current (the paper's peak Iq)
    positioning_iq_max: 92.0         # holding at the flexion stop (-2.8 rad) needs ~85 A
    motor_speed_limit: 450.294947014537  # 4300 rpm (no-load 4500 rpm; the burst peaks ~3400)
    k_min: 0.5                       # floor on k(q2) in omega_J = omega_m/k and Iq = tau_J/(k K_T)

    # Joint-space gains: tau_J [N m] = kp [N m/rad] * error + kd [N m s/rad] * speed error.
    positioning_kp: 600.0
    positioning_kd: 40.0
    flight_kp: 150.0
    flight_kd: 6.0
    landing_kp: 400.0
    landing_kd: 30.0
    gravity_compensation: 1.0        # x M g J(q2) fed forward in stance

    # Positioning: ramp to q2_0, then settled when inside the tolerances for settle_time.
    positioning_speed: 0.5           # rad/s
    settle_angle_tol: 0.02           # rad
    settle_speed_tol: 0.1            # rad/s
    settle_time: 0.3                 # s
    positioning_timeout: 15.0        # s from 'position'
    enable_timeout: 2.0              # s for the drive to reach OPERATION_ENABLED

    # Burst and flight.
    burst_timeout: 0.5               # s (the simulated burst lasts ~0.25 s)
    flight_arrive_tol: 0.05          # rad: flight -> landing once at the flight angle ...
    flight_arrive_speed: 1.0         # rad/s ... and slow
    flight_timeout: 0.5              # s: flight -> landing at the latest

    # Landing: touchdown = flexion pushed by the ground, then settle.
    touchdown_angle_error: 0.08      # rad below q2_landing
    touchdown_speed: 2.0             # rad/s of flexion
    landing_settle_tol: 0.05         # rad
    landing_settle_time: 0.3         # s
    landing_timeout: 3.0             # s from the start of landing

    # Watchdog.
    stale_state_ms: 50.0             # ms without a motor state (or between two stamps)

    # The process (not the jump): SCHED_FIFO for this node's threads when it runs on its own,
    # below the driver loop's 50, so a preempted GIL holder does not delay the answers (README,
    # "Real-time set-up"). Composed, the driver's executor_sched_priority applies. 0 = leave
    # the threads alone.
    executor_sched_priority: 40      # [0, 98]
    # The driver axis this controller jumps: only that axis's /evrr/drive_status counts.
    # Composed (jump_pipeline) it must be the driver's first axis.
    axis: knee
    # Not here: 'executor' (single | multi | events, default events). It is declared only when
    # the controller runs as its own process, so jump_pipeline (which reads this file too)
    # would refuse it; set it there with -p jump_controller:executor:=single.
