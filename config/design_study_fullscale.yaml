# EVRR-K design study: the full-scale robot of evrr_model.md §8 (paper Section IV, Algorithm 1).
# Plain YAML read by `optimize --study ...` (evrr_control/design/study.py), not a ROS params file.
# Units: SI (m, kg, s, rad, N m, W) unless the key's suffix says otherwise: _mm millimetres,
# _deg degrees, _s seconds, _rad radians. Everything is converted to SI when loaded.
# RANGE = {min, max, step}: the grid min, min+step, ... <= max (min = max: one point).
name: fullscale

leg:                      # LegParams: shank l1 (ankle-knee), thigh l2 (knee-hip)
  l1: 0.45                # m
  l2: 0.45                # m
  m1: 2.5                 # kg, shank
  m2: 5.0                 # kg, thigh
  m3: 20.0                # kg, torso/load at the hip (27.5 kg in all)

motor: {}                 # MotorParams overrides (rad/s, N m, W, V); {} = TQ-ILM8526 at 72 V

screw_lead_mm: 10.0       # ball-screw lead Q

# q2_0: 150, 130 and 110 deg of knee flexion (0 = straight leg).
initial_angles_rad: [-2.6180, -2.2689, -1.9199]

evrr:                     # ball screw on a crank: crank r, frame offset S0, assembly offset
  r_mm:            {min: 25.0,  max: 75.0,  step: 1.0}
  S0_mm:           {min: 100.0, max: 250.0, step: 5.0}
  delta_theta_deg: {min: -3.0,  max: 3.0,   step: 1.0}

frr:                      # fixed reduction ratio k (motor rad per joint rad), integer steps;
  k:               {min: 5, max: 60, step: 1}   # wide enough that the best k is interior

simulation:               # the paper's simplified explosive-jump model (model/takeoff.py)
  dt_s: 5.0e-4            # RK4 step; halving it changes H by < 1 mm (tests/test_takeoff.py)
  t_max_s: 1.0            # no take-off by then: "cannot jump"
  takeoff_angle_rad: -0.05  # end of the extension (the platform's straight hard stop)
  gravity_m_s2: 9.81
  screening_dtype: float32  # grid screened in single precision (~2x faster, H within ~2e-5 m),
                            # best candidates re-simulated in float64; float64: all in double

refine:                   # local refinement from the best grid design of each type and angle
  enabled: true           # EVRR-K: bounded Nelder-Mead on (r, S0, delta_theta); FRR-K: bounded k
  max_evaluations: 200    # simulations per refinement
