# driver_node: the drive backend and the 1 kHz loop. Use together with platform_1dof.yaml (the
# shared model.* parameters under '/**'). Table and meaning: evrr_drivers/driver/config.py
# (DRIVER_PARAM_SPECS, SIM_PARAM_SPECS), evrr_drivers/canopen_backend/config.py and
# evrr_drivers/ethercat_backend/config.py; every key
# here is declared by the node and every declared parameter is here (checked by
# tests/test_driver_node.py). SI units unless the name says otherwise.
driver_node:
  ros__parameters:
    # Lifecycle (a managed node): where the node goes by itself at start. unconfigured: wait for
    # configure on /driver_node/change_state; inactive: configured, loop running, commands refused;
    # active: commands taken (the drive still powers only on an explicit enable).
    autostart: active               # unconfigured | inactive | active
    backend: sim                    # sim | mujoco | canopen | ethercat
    # Axes: the backend's drives on one bus (one SYNC per period), in bus and message order.
    # Each is the joint '<axis>_motor' on /evrr/motor_state and /evrr/current_command and the
    # status 'evrr/<axis>_drive' on /evrr/drive_status; a fault of any axis safe-stops all. The
    # composed jump controller drives the first (keep 'knee' first); the others only by
    # /evrr/current_command (zero current until commanded). One axis 'knee': the messages of a
    # one-knee driver, byte for byte.
    axes: ['knee']                  # names [a-z][a-z0-9_]*, each once
    # Per-axis values, in axes order: one value per axis; an element 0 (and the default [0.0])
    # takes the scalar parameter named (iq_limit_a, sim.q2_0) for that axis.
    axes.iq_limit_a: [0.0]          # A, each in [0.1, model.motor.iq_peak]; 0 = iq_limit_a
    axes.sim.q2_0: [0.0]            # rad, each in [-pi, 0]; 0 = sim.q2_0 (sim and canopen.emulate)
    control_rate_hz: 1000           # [100, 2000] Hz; the drive's and the plant's period
    watchdog_ms: 5.0                # [1, 100] ms without a fresh command (stream started, drive enabled) -> zero current, then quick stop
    iq_limit_a: 92.0                # [0.1, model.motor.iq_peak] A, every axis (unless axes.iq_limit_a); commands beyond +-iq_limit_a are clamped, counted and warned (1/s)
    command_nan_policy: safe_stop   # NaN/inf command: safe_stop | reject (drop, count; previous stays in force)
    command_max_age_cycles: 1       # [1, 63]; 1 = only a command answering the previous cycle's state is applied, older ones are counted late and dropped
    sched_priority: 50              # [0, 99] SCHED_FIFO priority of the loop thread; 0 = don't ask; warns if not permitted
    executor_sched_priority: 40     # [0, 98], below sched_priority: SCHED_FIFO for the process's other threads (executor, middleware), so a preempted GIL holder cannot stall the loop; 0 (or sched_priority 0) = leave them
    cpu_affinity: [-1]              # CPUs for the loop thread, e.g. [1]; [-1] (or []) = no pinning; warns if not permitted
    lock_memory: true               # mlockall(MCL_CURRENT|MCL_FUTURE); warns if not permitted
    spin_us: 0                      # [0, 200] us: wake early and busy-wait to the deadline (CPU for jitter)
    executor: events                # events | single (rclpy executor for subscriptions, services, timers; events: least CPU)

    # Clock. realtime: the loop above on the machine's clock (what hardware needs). lockstep
    # (simulated backends only: sim, canopen with canopen.emulate): the driver owns simulation
    # time, publishes /clock, and advances one period when every participant lets it
    # (evrr_msgs_py/lockstep.py); every node then runs with use_sim_time. evrr_jump/evrr_launch
    # --clock lockstep set these (and use_sim_time) for the pipeline they start.
    clock: realtime                 # realtime | lockstep
    lockstep.participants: ['monitor']   # nodes whose permits on /evrr/lockstep the clock waits for; [''] = none
    lockstep.command_source: ''     # the participant answering every state ('' = none: composed)
    lockstep.timeout_ms: 5000.0     # [1000, 3.6e6] ms of wall clock a participant holding the clock may stay silent (or an answer may be missing) before it is lost (fault, safe stop)
    lockstep.real_time_factor: 0.0  # [0, 1000] simulated s per wall s at most; 0 = as fast as the participants allow

    # sim backend: the simulated Elmo drive on the model's plant (evrr_drivers.sim.SimElmoConfig)
    sim.q2_0: -2.27                 # [-pi, 0] rad initial knee angle (0 = straight), every axis (unless axes.sim.q2_0)
    sim.q2_dot_0: 0.0               # rad/s initial knee speed
    sim.current_loop_tau: 0.0003    # s, current-loop first-order lag
    sim.rated_current: 30.0         # A, 0x6075 (per-mille base of target torque / current actual)
    sim.encoder_bits: 18            # bit
    sim.peak_current: 0.0           # A, current-loop clamp; 0 = the motor's iq_peak
    sim.overcurrent_trip: 0.0       # A, |Iq command| tripping fault 0x2310; 0 = 1.25 x peak
    sim.overspeed_limit: 628.3185307179587   # rad/s (6000 rpm), |omega_m| tripping fault 0x8400
    sim.undervoltage_limit: 40.0    # V, bus voltage tripping fault 0x3220
    sim.bus_voltage: 0.0            # V; 0 = the motor's bus voltage
    sim.quick_stop_time: 0.01       # s, peak current to zero in quick stop
    sim.quick_stop_option_code: 2   # 0x605A
    sim.encoder_offset: 0.0         # rad, encoder reading at theta_m = 0
    sim.velocity_source: encoder    # encoder (position differences) | plant
    sim.sample_at_sync: true        # feedback latched at the SYNC, before this period's command acts (a real drive: one period of loop delay); false = at the period's end (no delay)

    # canopen backend: a real Elmo over python-can (or canopen.emulate: an emulated slave)
    canopen.interface: socketcan    # python-can interface: socketcan, pcan, kvaser, virtual, ...
    canopen.channel: can0           # socketcan: can0; pcan: PCAN_USBBUS1; virtual: any name
    canopen.bitrate: 1000000        # bit/s
    canopen.node_ids: [1]           # one per axis, in axes order, each in [1, 127] and once
    canopen.sdo_timeout_s: 0.3      # s per SDO during set-up
    canopen.reply_fraction: 0.8     # TPDO deadline after SYNC, fraction of the period
    canopen.max_missed_cycles: 10   # periods without fresh TPDOs -> DISCONNECTED
    canopen.heartbeat_ms: 0         # 0x1017 producer heartbeat; 0 = off
    canopen.mode_timeout_s: 0.5     # s for 0x6061 to show cyclic synchronous torque
    canopen.emulate: false          # true: emulated Elmo slave on an in-process virtual bus

    # ethercat backend: Elmo drives over EtherCAT through SOEM (pysoem), one slave per axis in
    # line order (or ethercat.emulate: emulated slaves on a private veth link); needs root
    ethercat.interface: eth0        # network interface of the segment (a port without an IP address)
    ethercat.netns: ""              # network namespace holding the interface; "" = the process's own
    ethercat.allow_ip: false        # true: use an interface that has an IP address (refused by default)
    ethercat.vendor_id: 154         # 0x9A (Elmo): the vendor id every slave must report
    ethercat.product_code: 198948   # 0x30924: the product code every slave must report; 0 = any
    ethercat.revision: 0            # the revision every slave must report; 0 = any
    ethercat.rated_current_a: 0.0   # A written to 0x6075 and read back; 0 = read the drive's
    ethercat.max_bad_frames: 3      # consecutive cycles without a good frame -> DISCONNECTED (safe stop)
    ethercat.state_check_cycles: 10 # every slave's AL state read each N cycles (leaving OP is a fault)
    ethercat.state_timeout_s: 2.0   # s each slave has for PREOP, SAFEOP, OP
    ethercat.receive_timeout_us: 800  # us the process-data frame has to come back
    ethercat.measure_exchanges: 200 # exchanges timed at configure; their p99 must fit in the period
    ethercat.mode_timeout_s: 0.5    # s for 0x6061 to show cyclic synchronous torque
    ethercat.dc_sync0: false        # true: SYNC0 = period, shift period/2 (false: free run; see README)
    ethercat.emulate: false         # true: emulated Elmo slaves on a private veth link in a netns
    ethercat.emulator_rt_priority: 49  # SCHED_FIFO priority of the emulator's process (below the loop's 50)
