# rtexo: the configuration that reproduces the paper (see ../shared/PAPER-NOTES.md).
# Every number below is the paper's unless a comment says "choice": those fill gaps the paper
# leaves (Table 1 and Table 2 are missing from its text) and are documented in docs/science.md.
# Units: rad, rad/s, Nm, N, m, s, Hz. Joint indices are 1-based in comments, lists are [joint1, joint2].

robot:
  name: paper2dof
  # the rigid-body model the controller compensates with (SPEC section 10)
  model:
    kind: paper2dof
    # (46) dynamic parameters of the 2-DOF planar arm, regressor (45)
    theta: [2.351, 0.084, 0.102, 2.288, 0.175, 38.465, 1.825]
  # Sect. 4.1: constants that satisfy Properties 2, 6, 7, 8 (per-joint lists in joints order)
  properties:
    mu_m: 0.088
    mu_M: 2.533
    mu_Mi: [2.526, 0.213]
    k_c: 0.146
    k_ci: [0.136, 0.084]
    f_m: 0.175
    f_M: 2.288
    f_Mi: [2.288, 0.175]
    B_gi: [40.29, 1.825]

# The joints, stated once: their order is the order of every per-joint list in this file.
# torque_limit is T_i of (3). choice: the fault monitor's joint envelope. The paper's arm has no
# end stops and JS-TC, which ignores the wearer, is driven more than a turn away: these limits let
# the comparison run to its end. A configuration for hardware must set the real range of motion.
joints:
  - name: shoulder
    drive: drive1
    torque_limit: 200.0
    position_limits: [-20.0, 20.0]
    velocity_limit: 15.0
  - name: elbow
    drive: drive2
    torque_limit: 15.0
    position_limits: [-20.0, 20.0]
    velocity_limit: 15.0

# The devices on the bus: each with its hardware interface (kind), CANopen node id, EDS (a
# packaged name from config/eds/ or a path to the vendor's EDS or DCF), the identity the master
# checks (0x1000, 0x1018), and what the master writes at boot. The drives' defaults are in
# rtexo/hardware/cia402.py (mapping: TPDO1 position + velocity every SYNC, TPDO2 statusword every
# 10th SYNC, RPDO1 controlword + target torque). choice: realistic actuators, documented in
# docs/canopen.md: a 16384-increment encoder (4096 lines x4) on both; shoulder: 625 mNm rated
# motor torque x 160:1 harmonic drive = 100 Nm per 1000 per mille (torque resolution 0.1 Nm);
# elbow: 75 mNm x 100:1 = 7.5 Nm per 1000 per mille (7.5 mNm). 0x6072 is set to T_i.
devices:
  - name: drive1
    kind: cia402
    node_id: 1
    eds: rtexo-cia402-drive.eds
    identity: {vendor_id: 0x5254584F, product_code: 0x402, device_type: 0x00020192}
    rated_torque_mNm: 625
    gear_ratio: [160, 1]
    encoder_increments: [16384, 1]
    network_time_object: 0x2F00   # the emulated devices take the network time of cycle 0 here
  - name: drive2
    kind: cia402
    node_id: 2
    eds: rtexo-cia402-drive.eds
    identity: {vendor_id: 0x5254584F, product_code: 0x402, device_type: 0x00020192}
    rated_torque_mNm: 75
    gear_ratio: [100, 1]
    encoder_increments: [16384, 1]
    network_time_object: 0x2F00
  - name: emg
    kind: emg_amplifier
    node_id: 3
    eds: rtexo-emg-amplifier.eds
    identity: {vendor_id: 0x5254584F, product_code: 0x301, device_type: 0}
    channels: [biceps, triceps]
    network_time_object: 0x2F00

cycle:
  dt: 0.001                      # 1 kHz
  duration: 36.0                 # T of (60)

# (48)-(49): q_d1 = pi/2 + sin(w t), q_d2 = cos(w t); B_dv = w, B_da = w^2 (Sect. 4.3)
trajectory:
  kind: paper
  omega: 1.0

# The CAN bus (SPEC section 4): standard CANopen (CiA 301) with CiA 402 drives, the controller
# the configuring NMT master. udp_loopback: python-can's UDP multicast transport pinned to
# 127.0.0.1 (cross-process rehearsal on one host); socketcan:can0 (or pcan, kvaser, ...) for real
# drives. bitrate and options (any python-can keyword) are passed to can.Bus.
bus:
  interface: udp_loopback
  channel: 239.74.163.2
  bitrate: 1000000               # classic CAN, 1 Mbit/s
  options: {}
  master_node_id: 127            # the devices consume its heartbeat (0x1016)
  heartbeat_period_s: 0.1        # the master's heartbeat producer time
  sync_counter_overflow: 240     # 0x1019: SYNC carries a counter 1..240 (devices count missed SYNCs)
  time_every_cycles: 100         # TIME (0x100) before every 100th SYNC: the network time of that SYNC
  boot_timeout_s: 2.0            # every configured device's boot-up within this after reset communication

# The controller's fault monitor (SPEC section 6). This VM stalls for several ms now and then:
# the stale limit is tens of ms, not one cycle.
safety:
  stale_limit_s: 0.1             # drive state older than this -> FAULT (host stalls here reach 15-70 ms)
  emg_stale_limit_s: 0.1         # EMG older than this -> tau_e degrades to 0 (event)
  heartbeat_timeout_s: 0.25      # a node's heartbeat missing this long -> FAULT (2.5x producer time);
                                 # also written to the devices' 0x1016 for the master's heartbeat
  connect_timeout_s: 5.0         # CONNECTING: heartbeats and first frames from every node
  enable_timeout_s: 1.0          # ENABLING: the CiA 402 enable sequence
  stop_hold_s: 0.2               # STOPPING: the reference freezes and the law holds the arm this
                                 # long, then "disable operation": brakes take the load, torque 0
  fault_linger_s: 0.2            # FAULT: keep commanding zero torque this long before exiting

# The realtime loop (SPEC section 5, docs/timing.md)
timing:
  collect_window_s: 0.0006       # realtime: wait this long after SYNC for the cycle's frames
  lockstep_timeout_s: 1.0        # lockstep: frames of a cycle missing this long -> FAULT
  sched_fifo_priority: 80        # SCHED_FIFO priority when permitted (0: do not ask)
  cpu_affinity: null             # e.g. [1]; null leaves the affinity alone
  mlockall: true
  spin_s: 0.0001                 # busy-wait this much before a deadline, only under SCHED_FIFO
  collect_spin: true             # poll the bus for the cycle's answers instead of sleeping in
                                 # select(), only under SCHED_FIFO (waking a halted vCPU costs
                                 # ~70 us a hop on this KVM guest; docs/timing.md)
  collect_spin_s: 0.0003         # ... for at most this long after SYNC, then select(): a plant
                                 # on the same CPU at a lower priority still gets to answer

# The plant simulator's own section (sim_plant): the arm, the emulated drives and the wearer.
# `rtexo run` (the controller) never reads it.
plant:
  initial_q: [1.0, 0.5]
  initial_dq: [0.0, 0.0]
  # RK4 sub-steps per 1 ms cycle (choice: 1; 2 or 4 sub-steps change q by at most 8e-6 rad over
  # the paper run, a few position quanta of the state frame, and |xi| not at all to 1e-5)
  substeps: 1
  # sim-plant busy-polls the bus while frames are due (from just before each SYNC until it is in,
  # and from its answer until the commands are in): real drives answer in hardware, not after an
  # OS wake-up. Realtime mode under SCHED_FIFO only; ~30 % of a core (docs/timing.md)
  spin_poll: true
  # sim-plant makes its answer to the next SYNC as soon as the cycle's commands are in, and sends
  # it the moment that SYNC comes (real drives answer from hardware); anything else that comes
  # first (a TIME, a late command, an SDO, a SYNC counter that jumped) puts the plant's state back
  # and it answers at the SYNC, so the run is the same bit for bit either way (docs/timing.md)
  prepare_answer: true
  # The emulated CiA 402 drives' own protections
  drives:
    command_timeout_s: 0.1         # no torque command for this long in Operation Enabled -> EMCY 0x8250
    quick_stop_damping: [200.0, 15.0]  # Nm s/rad, bounded by T_i: 20 / 2 let joint 2 fall 0.6-3.8 rad
                                     # against gravity before the brake (docs/safety.md)
    quick_stop_max_s: 0.3           # then the brake holds the joint
    standstill_velocity: 0.02      # rad/s: quick stop complete, brake engaged
  wearer:
    model: synthetic                # synthetic or replay (each owns its section below)
    # What acts on the arm. emg_model (the paper's simulation): the Hill model applied to the
    # wearer's own EMG through the same pre-processing, so the estimate differs from the truth only
    # by transport, one cycle and quantisation. activation: the Hill model of the prescribed
    # activation, so estimation noise acts as a disturbance (a harsher, less idealised rehearsal).
    torque_source: emg_model
    synthetic:
      seed: 7
      # Prescribed elbow torque (Fig. 1-like): small for 8 s, then rising towards the 8.5 Nm bound
      # by the end of the run. Split between biceps and triceps by co_contraction (fraction of the
      # activation the triceps gets relative to the biceps).
      baseline_nm: 0.4
      baseline_wobble_nm: 0.25       # slow variation during the quiet phase
      wobble_hz: 0.35
      ramp_start_s: 8.0
      ramp_end_s: 36.0
      peak_nm: 8.3
      co_contraction: 0.8
      # synthetic sEMG: band-limited Gaussian noise (Shwedyk spectrum, poles f_low / f_high) whose
      # standard deviation follows the activation, plus white baseline noise
      spectrum_f_low_hz: 60.0
      spectrum_f_high_hz: 120.0
      baseline_noise_mV: 0.005
      joint: elbow                  # the joint whose torque the profile prescribes
    replay:
      # CSV with time_s and <muscle>_mV columns; muscles absent from the file are silent (white
      # baseline noise of this level, seeded)
      csv: null
      seed: 7
      baseline_noise_mV: 0.005

impedance:
  # (14) F(s) = [H_E s^2 + D_E s + K_E]^-1. Joint 2 is the paper's; joint 1 (choice) copies it:
  # tau_e1 = 0 (M_e1 = 0) so q_e1 stays 0 whatever these are.
  H_E: [2.0, 2.0]
  D_E: [25.0, 25.0]
  K_E: [10.0, 10.0]
  # Assumption 4 bounds used by (16)-(18) and (25)
  B_ep: 0.85
  B_ev: 0.15
  B_ea: 0.3

emg:
  sample_rate: 1000.0
  # causal pre-processing (Sect. 2.3): Butterworth high-pass in 10-30 Hz, full-wave rectify,
  # Butterworth low-pass in 2-10 Hz. Choice: 20 Hz order 4 and 2 Hz order 2: the smallest
  # low-pass in the range keeps q_e'' of synthetic sEMG inside B_ea = 0.3 (6 Hz: 0.51, 2.5 Hz: 0.29,
  # 2 Hz: 0.25); its price is about 110 ms of envelope lag (CEINMS filters offline at 30 / 6 Hz).
  highpass_hz: 20.0
  highpass_order: 4
  lowpass_hz: 2.0
  lowpass_order: 2
  # (12), (47): tau_e = sigma_s(u_e; L_e, M_e); the shoulder is free: M_e1 = 0 -> tau_e1 = 0
  M_e: [0.0, 8.5]
  L_e_ratio: 0.9
  # EMG quality monitor (per channel, over tumbling windows of window_s)
  quality:
    window_s: 0.25
    flat_rms_mV: 0.001           # lead-off / flat line: high-passed RMS below this
    clip_mV: 3.2                 # |raw| at or above this counts as clipped (ADC rail 3.2767 mV)
    clip_fraction: 0.02          # more than this fraction of clipped samples in the window
    offset_mV: 0.5               # |mean(raw)| above this is a DC offset
    mains_hz: 50.0               # mains hum: the line frequency (60 in the Americas) ...
    hum_fraction: 0.6            # ... holding more than this fraction of the high-passed power
  on_bad_channel: degrade        # degrade (tau_e -> 0 for that joint, event) or fault
  muscles:
    - name: biceps
      model: hill                # the muscle model (5)-(10)
      mvc: 0.2                   # choice: MVC envelope in mV (the paper's database units are not ours)
      # (11): moment arm per joint the muscle spans, m (the paper's sign; a biarticular muscle
      # lists two joints)
      moment_arms: {elbow: 0.0153}
      k_A: -2.0                  # (4)
      pennation_deg: 0.0         # (5)
      f_M0: 400.0                # N (the paper prints Nm)
      h: [-2.06, 6.16, -3.13]    # (8)
      l: 0.8
    - name: triceps
      model: hill
      mvc: 0.2
      moment_arms: {elbow: 0.01}  # m; positive as in the paper (an extensor would be negative)
      k_A: -2.0
      pennation_deg: 10.0
      f_M0: 600.0
      h: [-2.06, 6.16, -3.13]
      l: 0.8

controllers:
  # Gains: Table 1 is missing from the paper's text. Choice (docs/science.md): K_D is the
  # starting point of PAPER-NOTES (20, 2); K_P is raised from (50, 30) to (400, 120) because the
  # one-cycle command delay of CiA 402 cyclic-synchronous torque (up to 38 Nm/s x 1 ms of gravity
  # torque on joint 1 at most, 18 Nm/s along q_d) left |xi| near 5e-4 rad over the last 5 s; now
  # ~9e-5 rad. Every positive
  # diagonal gain satisfies the analysis, and (24) does not depend on the gains.
  jsic:
    K_P: [400.0, 120.0]
    K_D: [20.0, 2.0]
    M_P: [40.0, 2.0]             # (50)
    L_P: [36.0, 1.8]
    M_D: [40.0, 2.0]             # (51)
  jstc:
    # ref. [7] via (52)-(55). Gains: choice, the same K_P/K_D as JS-IC for a like-for-like
    # comparison; adaptation as below.
    K_P: [400.0, 120.0]
    K_D: [20.0, 2.0]
    M_P: [40.0, 4.0]
    L_P: [36.0, 3.6]
    M_D: [40.0, 4.0]
    M_a: [2.939, 0.105, 0.127, 2.86, 0.219, 48.081, 2.281]
    L_a_ratio: 0.9
    phi0: [2.88, 0.103, 0.125, 2.803, 0.214, 47.119, 2.235]
    Gamma: [0.5, 0.05, 0.05, 0.5, 0.05, 5.0, 0.5]
    epsilon: 1.0
  tsic:
    # ref. [15] via (56)-(59). theta_k: the true link lengths (m); theta_k0: the initial estimate
    theta_k: [0.45, 0.45]
    theta_k0: [0.5, 0.6]
    theta_d0: [2.0, 0.15, 0.15, 30.0, 1.05]
    H_E: [2.0, 2.0]
    D_E: [50.0, 50.0]
    K_E: [150.0, 150.0]
    lambda: 10.0
    K_P: [900.0, 900.0]
    K_D: [60.0, 60.0]
    # choice: the Cartesian PD of (56) bounded in the paper's own style (as (21) and (52) bound
    # theirs): -s_P(K_P xi) - s_D(K_D zeta), s_P = sigma_s(.; 0.9 M_P, M_P), s_D = sigma_h(.; M_D),
    # in m/s^2 per axis. Unbounded as printed, u reaches (1061, 153) Nm in the first 0.02 s and
    # only the drives' clamp holds it; with 10 m/s^2 the peak is (123, 22) Nm (docs/science.md 2.1)
    M_P: [10.0, 10.0]
    M_D: [10.0, 10.0]
    Gamma_d: [0.1, 0.01, 0.01, 1.0, 0.1]
    Gamma_k: [0.01, 0.01]
    Lambda_k: [10.0, 10.0]
    # guarded inverse of J near sin(q2) = 0: damped least squares with this damping (m^2)
    jacobian_damping: 1.0e-4
    # the causal derivative filter that provides q_ddot for [H - H_0] q_ddot (rad/s bandwidth)
    accel_filter_bandwidth: 100.0
