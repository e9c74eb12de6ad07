# monitor: joint quantities (evrr_model.md §6), the jump report and the bag. Use together with
# platform_1dof.yaml (the shared model.* parameters under '/**'). Table and meaning:
# evrr_control/monitor/node.py (MONITOR_PARAM_SPECS); every key here is declared by the node
# and every declared monitor parameter is here (checked by tests/test_monitor_node.py).
monitor:
  ros__parameters:
    record: true               # record every /evrr topic and /diagnostics to a rosbag2 MCAP bag
    bag_dir: ""                # bag directory (must not exist or be empty); "" = runs/<UTC time>/bag
    bag_chunk_size: 65536      # [1024, 67108864] bytes per MCAP chunk: a crash loses at most the chunk being filled
    bag_flush_period: 0.25     # [0.001, 60] s: an unfinished chunk is written out after this long
    bag_queue_size: 200000     # [1000, 1e7] messages the writer thread may fall behind before dropping (warned)
    subscription_depth: 10000  # [10, 100000] history depth of the monitor's and the recorder's subscriptions
    min_ratio: 0.5             # [1e-6, 100] floor of |k(q2)| in omega_J = omega_m / k (k >= 1.28 inside the travel)
    report_max_samples: 120000 # [1000, 1e7] motor-state samples kept for one jump's report
    diagnostics_period: 1.0    # [0.1, 60] s between the monitor's /diagnostics statuses
    executor: events           # events | single | multi (rclpy executor; events costs least CPU per message)
    sched_priority: 0          # [0, 98] SCHED_FIFO for the monitor's threads in real time, e.g. 30: live lag p99 ~1.5 ms instead of ~15 ms, ~1.3x the CPU; 0 = SCHED_OTHER
    lockstep_lead_ms: 500.0    # [10, 10000] ms: lockstep (use_sim_time): how far the clock may run ahead of the newest recorded motor state
