# The 1-DOF jumping platform of the EVRR-K experiment (evrr_model.md §7), shared by every node
# ('/**' wildcard): the simulated hardware, the jump controller and the monitor compute with the
# same knee. SI units (rad, m, kg, N m, A, W, rad/s). Table: evrr_control/platform_params.py.
/**:
  ros__parameters:
    model.mechanism: ball_screw          # ball_screw (EVRR-K) | fixed (FRR-K, uses model.fixed_ratio.k)
    model.fixed_ratio.k: 22.0
    # Homing: the motor-angle reading at a known knee angle (the sim's encoder is homed here).
    model.homing.motor_angle_ref: 0.0
    model.homing.q2_ref: -1.5707963267948966   # 90 deg of flexion
    # Leg: l1 = l2 = 0.42 m; shank 3.16 kg, thigh 1.77 kg, load at the hip 20 kg (24.93 kg).
    model.leg.l1: 0.42
    model.leg.l2: 0.42
    model.leg.m1: 3.16
    model.leg.m2: 1.77
    model.leg.m3: 20.0
    # Ball screw on a crank: r = 47 mm, S0 = 259 mm, lead Q = 10 mm/rev.
    model.ball_screw.r: 0.047
    model.ball_screw.S0: 0.259
    model.ball_screw.Q: 0.01
    model.ball_screw.delta_theta: 0.0
    # TQ-ILM8526 at 72 V: 9.37 N m / 92 A peak, 1.5 kW, high-loss from 3000 rpm, no-load 4500 rpm.
    model.motor.tau_peak: 9.37
    model.motor.iq_peak: 92.0
    model.motor.p_peak: 1500.0
    model.motor.omega_high_loss: 314.1592653589793   # 3000 rpm
    model.motor.omega_no_load: 471.23889803846896    # 4500 rpm
    model.motor.rotor_inertia: 0.000115              # 1.15 kg cm^2 (third-party figure)
    model.motor.pole_pairs: 10
    model.motor.bus_voltage: 72.0
    # Higher-fidelity plant (simulated hardware only).
    model.plant.screw_efficiency: 0.9
    model.plant.track_viscous: 10.0
    model.plant.track_coulomb: 5.0
    model.plant.coulomb_velocity_scale: 0.001
    model.plant.q2_min: -2.8
    model.plant.q2_max: -0.05
    model.plant.hard_stop_stiffness: 5000.0
    model.plant.hard_stop_damping: 50.0
    model.plant.ground_restitution: 0.0
    model.plant.substeps: 10
    model.plant.g: 9.81
