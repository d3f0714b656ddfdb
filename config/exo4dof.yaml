# rtexo: a 4-DOF upper-limb rehabilitation exoskeleton (right arm) beyond the paper's 2-DOF arm:
# shoulder flexion/extension, abduction/adduction, internal/external rotation and elbow flexion,
# modelled by config/urdf/exo4dof.urdf (masses, inertias, limits and their sources:
# config/urdf/README.md), four CiA 402 drives and the EMG amplifier on one CAN bus, a reaching
# exercise, JS-IC. docs/models.md explains every choice below ("choice" marks those that are ours).
# Units: rad, rad/s, Nm, N, m, s, Hz. Lists are in joints order:
# [shoulder_flexion, shoulder_abduction, shoulder_rotation, elbow_flexion].

robot:
  name: exo4dof
  # the rigid-body model (SPEC section 10): the URDF through pinocchio; its movable joints are the
  # joints below (by name); T_i may not exceed a joint's <limit effort>
  model:
    kind: urdf
    path: exo4dof.urdf             # packaged (config/urdf/); or a path to your own URDF
    end_effector: handle           # the handle at the centre of the hand
  # Sect. 4.1 constants of this model over the URDF's joint ranges: rtexo.dynamics
  # bounding_constants(model, margin=0.01) (4096 samples, 4 refinements), rounded outwards.
  # Computed: mu_m 0.007373, mu_M 0.8492, mu_Mi (0.8161, 0.8120, 0.2040, 0.2335), k_c 0.4755,
  # k_ci (0.4029, 0.4547, 0.1926, 0.2262), F = diag(1.0, 1.0, 0.5, 0.3) (the URDF's damping),
  # B_gi (17.87, 17.80, 3.918, 3.704). tests/test_exo4dof.py checks that these cover the model.
  properties:
    mu_m: 0.0072
    mu_M: 0.858
    mu_Mi: [0.825, 0.821, 0.207, 0.236]
    k_c: 0.481
    k_ci: [0.407, 0.460, 0.195, 0.229]
    f_m: 0.3
    f_M: 1.0
    f_Mi: [1.0, 1.0, 0.5, 0.3]
    B_gi: [18.06, 17.98, 3.96, 3.75]

# The joints, stated once. torque_limit: T_i of (3), here the URDF's <limit effort>.
# position_limits / velocity_limit: the fault monitor's envelope, the URDF's ranges and limits.
joints:
  - name: shoulder_flexion
    drive: drive1
    torque_limit: 50.0
    position_limits: [-0.70, 2.80]
    velocity_limit: 4.0
  - name: shoulder_abduction
    drive: drive2
    torque_limit: 50.0
    position_limits: [-0.35, 2.10]
    velocity_limit: 4.0
  - name: shoulder_rotation
    drive: drive3
    torque_limit: 15.0
    position_limits: [-1.40, 1.20]
    velocity_limit: 4.0
  - name: elbow_flexion
    drive: drive4
    torque_limit: 15.0
    position_limits: [0.0, 2.50]
    velocity_limit: 5.0

# choice: actuators of the size the URDF's effort limits ask for (docs/models.md): shoulder
# flexion and abduction 400 mNm rated motor torque x 160:1 harmonic drive = 64 Nm per 1000 per
# mille (0.064 Nm resolution); rotation and elbow 200 mNm x 100:1 = 20 Nm (0.02 Nm); a
# 16384-increment encoder on every motor. 0x6072 is set to T_i.
devices:
  - name: drive1
    kind: cia402
    node_id: 1
    eds: rtexo-cia402-drive.eds
    identity: {vendor_id: 0x5254584F, product_code: 0x402, device_type: 0x00020192}
    rated_torque_mNm: 400
    gear_ratio: [160, 1]
    encoder_increments: [16384, 1]
    network_time_object: 0x2F00
  - name: drive2
    kind: cia402
    node_id: 2
    eds: rtexo-cia402-drive.eds
    identity: {vendor_id: 0x5254584F, product_code: 0x402, device_type: 0x00020192}
    rated_torque_mNm: 400
    gear_ratio: [160, 1]
    encoder_increments: [16384, 1]
    network_time_object: 0x2F00
  - name: drive3
    kind: cia402
    node_id: 3
    eds: rtexo-cia402-drive.eds
    identity: {vendor_id: 0x5254584F, product_code: 0x402, device_type: 0x00020192}
    rated_torque_mNm: 200
    gear_ratio: [100, 1]
    encoder_increments: [16384, 1]
    network_time_object: 0x2F00
  - name: drive4
    kind: cia402
    node_id: 4
    eds: rtexo-cia402-drive.eds
    identity: {vendor_id: 0x5254584F, product_code: 0x402, device_type: 0x00020192}
    rated_torque_mNm: 200
    gear_ratio: [100, 1]
    encoder_increments: [16384, 1]
    network_time_object: 0x2F00
  - name: emg
    kind: emg_amplifier
    node_id: 5
    eds: rtexo-emg-amplifier.eds
    identity: {vendor_id: 0x5254584F, product_code: 0x301, device_type: 0}
    channels: [biceps, triceps, deltoid_anterior]
    tpdo:                          # three channels and the status: 7 bytes, one frame per SYNC
      - objects: ["0x2000:1", "0x2000:2", "0x2000:3", "0x2001"]
    network_time_object: 0x2F00

# Bus budget (rtexo bus-load config/exo4dof.yaml; docs/models.md "Bus budget"): classic CAN at
# 1 Mbit/s, worst-case stuffing. At 1 kHz the cycle needs SYNC 65 + 4 x (TPDO1 135 + RPDO1 95 +
# TPDO2 75 / 10) + EMG 125 bits = 1140 bits per ms: 114 % of the bus, it does not fit. choice: run
# the cycle at 500 Hz (57.4 % worst case with TIME and heartbeats, within 70 %) rather than a second
# bus or CAN FD, which the standard CiA 402 drives of a rehearsal do not need: a reaching exercise
# moves at under 0.5 rad/s, and the EMG path is checked at 500 Hz (tests/test_exo4dof.py).
cycle:
  dt: 0.002                      # 500 Hz
  duration: 24.0                 # two reaches out and back

# choice: a forward reach from the arm at the side, elbow flexed, to the arm raised forward and out,
# elbow extended; minimum jerk in 5 s, a 1 s rest at each end. ||q_1 - q_0|| = 1.1 rad:
# B_dv = 15/8 x 1.1 / 5 = 0.4125 rad/s, B_da = 10/sqrt(3) x 1.1 / 25 = 0.254 rad/s^2 (Assumption 3:
# B_dv < f_m / k_c - B_ev = 0.524; this arm's friction is small next to its Coriolis constant)
trajectory:
  kind: reach
  start: [0.2, 0.15, 0.0, 1.4]
  target: [0.9, 0.35, 0.2, 0.6]
  move_s: 5.0
  hold_s: 1.0

# The CAN bus (SPEC section 4), as in paper.yaml
bus:
  interface: udp_loopback
  channel: 239.74.163.2
  bitrate: 1000000
  options: {}
  master_node_id: 127
  heartbeat_period_s: 0.1
  sync_counter_overflow: 240
  time_every_cycles: 100         # TIME every 0.2 s at 500 Hz
  boot_timeout_s: 2.0

safety:
  stale_limit_s: 0.1
  emg_stale_limit_s: 0.1
  heartbeat_timeout_s: 0.25
  connect_timeout_s: 5.0
  enable_timeout_s: 1.0
  stop_hold_s: 0.2
  fault_linger_s: 0.2

timing:
  collect_window_s: 0.0006
  lockstep_timeout_s: 1.0
  sched_fifo_priority: 80
  cpu_affinity: null
  mlockall: true
  spin_s: 0.0001
  collect_spin: true

plant:
  initial_q: [0.2, 0.15, 0.0, 1.4]     # the reach's start posture
  initial_dq: [0.0, 0.0, 0.0, 0.0]
  substeps: 1
  spin_poll: true
  prepare_answer: true     # the next SYNC's answer made once the commands are in (config/paper.yaml)
  drives:
    command_timeout_s: 0.1
    quick_stop_damping: [50.0, 50.0, 15.0, 15.0]   # Nm s/rad, bounded by T_i
    quick_stop_max_s: 0.3
    standstill_velocity: 0.02
  wearer:
    model: synthetic
    torque_source: emg_model
    synthetic:
      seed: 11
      # choice: the wearer helps with the elbow (biceps, with the triceps co-contracting); the
      # biceps' long head and the anterior deltoid act on shoulder flexion too
      joint: elbow_flexion
      baseline_nm: 0.3
      baseline_wobble_nm: 0.2
      wobble_hz: 0.35
      ramp_start_s: 2.0
      ramp_end_s: 20.0
      peak_nm: 3.5
      co_contraction: 0.4
      spectrum_f_low_hz: 60.0
      spectrum_f_high_hz: 120.0
      baseline_noise_mV: 0.005

impedance:
  # (14) per joint. (16) k_E >= M_e / B_ep, (17) h_E >= B_ea / B_ev, (18) d_E >= 1.25 k_E h_E;
  # choice: the smallest round values that satisfy them (abduction and rotation have no muscle,
  # M_e = 0: q_e stays 0 there). B_ea = 0.4: the shoulder's tau_e is 1.2 Nm when RUNNING begins
  # (q_e'' = tau_e / h_E at rest) and the elbow's wobble reaches q_e'' = 0.28 with h_E = 2
  H_E: [4.0, 4.0, 4.0, 4.0]
  D_E: [150.0, 100.0, 100.0, 100.0]
  K_E: [30.0, 20.0, 20.0, 20.0]
  B_ep: 0.3
  B_ev: 0.1
  B_ea: 0.4

emg:
  # one sample per SYNC: 500 Hz. The pre-processing of paper.yaml (20 Hz high-pass, 2 Hz low-pass)
  # keeps well inside the 250 Hz Nyquist band; surface EMG above 250 Hz is lost, the envelope is not
  sample_rate: 500.0
  highpass_hz: 20.0
  highpass_order: 4
  lowpass_hz: 2.0
  lowpass_order: 2
  # (12): shoulder flexion and elbow carry the wearer's torque; abduction and rotation are free
  M_e: [8.0, 0.0, 0.0, 5.0]
  L_e_ratio: 0.9
  quality:
    window_s: 0.25
    flat_rms_mV: 0.001
    clip_mV: 3.2
    clip_fraction: 0.02
    offset_mV: 0.5
    mains_hz: 50.0
    hum_fraction: 0.6
  on_bad_channel: degrade
  # choice: the Hill model of paper.yaml with maximal isometric forces of the order of the upper-
  # limb model of Holzbaur, Murray, Delp (Ann. Biomed. Eng. 33(6), 2005: BIClong, TRIlong, DELT1)
  # and moment arms of the order of its elbow and shoulder-flexion ones; recalled, not copied
  # (docs/models.md). Extensors have negative moment arms here.
  muscles:
    - name: biceps                 # long head: biarticular, flexes the shoulder and the elbow
      model: hill
      mvc: 0.2
      moment_arms: {shoulder_flexion: 0.02, elbow_flexion: 0.035}
      k_A: -2.0
      pennation_deg: 0.0
      f_M0: 624.0
      h: [-2.06, 6.16, -3.13]
      l: 0.8
    - name: triceps                # long head, taken on the elbow only
      model: hill
      mvc: 0.2
      moment_arms: {elbow_flexion: -0.02}
      k_A: -2.0
      pennation_deg: 12.0
      f_M0: 798.0
      h: [-2.06, 6.16, -3.13]
      l: 0.8
    - name: deltoid_anterior
      model: hill
      mvc: 0.2
      moment_arms: {shoulder_flexion: 0.03}
      k_A: -2.0
      pennation_deg: 22.0
      f_M0: 1142.0
      h: [-2.06, 6.16, -3.13]
      l: 0.8

controllers:
  # choice (docs/models.md): (24) leaves M_P + M_D < T - B_D - M_e = 23.1, 31.2, 10.7, 6.0 Nm;
  # K_P, K_D for a 2 ms cycle with a one-cycle command delay (K_D dt / inertia well below 1 on
  # the lightest joint, the rotation with about 0.03 kg m^2 when the elbow is bent)
  jsic:
    K_P: [300.0, 300.0, 60.0, 80.0]
    K_D: [10.0, 10.0, 2.0, 3.0]
    M_P: [12.0, 15.0, 5.0, 3.0]
    L_P: [10.8, 13.5, 4.5, 2.7]
    M_D: [10.0, 10.0, 4.0, 2.5]
  jstc:
    # ref. [7] via (52)-(55) on the URDF's regressor: 10 parameters per moving body (pinocchio's
    # m, m c, I about the joint frame, in shoulder_flexion .. elbow_flexion order), then F_v and
    # F_c per joint (rtexo.dynamics.UrdfModel.parameter_names). choice, as paper.yaml's: the JS-IC
    # gains; M_a = 1.25 |theta| + 0.01, the estimate starts 20 % off (phi0 = 1.2 theta), Gamma =
    # 0.2 |theta| + 0.001
    K_P: [300.0, 300.0, 60.0, 80.0]
    K_D: [10.0, 10.0, 2.0, 3.0]
    M_P: [12.0, 15.0, 5.0, 3.0]
    L_P: [10.8, 13.5, 4.5, 2.7]
    M_D: [10.0, 10.0, 4.0, 2.5]
    M_a: [1.51, 0.16, 0.01, 0.01, 0.011875, 0.01, 0.0271875, 0.01, 0.01, 0.0271875,
          1.26, 0.01, 0.135, 0.0475, 0.027375, 0.01, 0.013625, 0.01, 0.01375, 0.02625,
          4.635, 0.01, 0.1425, 0.909362, 0.258944, 0.01, 0.249956, 0.01, 0.0456812, 0.027305,
          2.8225, 0.01, 0.04, 0.481994, 0.125847, 0.01, 0.124647, 0.01, 0.0145, 0.0135462,
          1.26, 1.26, 0.635, 0.385, 0.01, 0.01, 0.01, 0.01]
    L_a_ratio: 0.9
    phi0: [1.44, -0.144, 0.0, 0.0, 0.0018, 0.0, 0.0165, 0.0, 0.0, 0.0165,
           1.2, 0.0, -0.12, 0.036, 0.01668, 0.0, 0.00348, 0.0, 0.0036, 0.0156,
           4.44, 0.0, -0.1272, -0.863388, 0.238986, 0.0, 0.230358, 0.0, -0.034254, 0.0166128,
           2.7, 0.0, -0.0288, -0.453114, 0.111213, 0.0, 0.110061, 0.0, -0.00432, 0.0034044,
           1.2, 1.2, 0.6, 0.36, 0.0, 0.0, 0.0, 0.0]
    Gamma: [0.241, 0.025, 0.001, 0.001, 0.0013, 0.001, 0.00375, 0.001, 0.001, 0.00375,
            0.201, 0.001, 0.021, 0.007, 0.00378, 0.001, 0.00158, 0.001, 0.0016, 0.0036,
            0.741, 0.001, 0.0222, 0.144898, 0.040831, 0.001, 0.039393, 0.001, 0.006709, 0.0037688,
            0.451, 0.001, 0.0058, 0.076519, 0.0195356, 0.001, 0.0193436, 0.001, 0.00172, 0.0015674,
            0.201, 0.201, 0.101, 0.061, 0.001, 0.001, 0.001, 0.001]
    epsilon: 1.0
