"""Names of the telemetry fields: the per-cycle state sample of SPEC section 7 (this order, then
the extra columns), and the plant's ground truth."""

STATE_FIELDS = (
    "t", "k", "q1", "q2", "dq1", "dq2", "qd1", "qd2", "dqd1", "dqd2", "ddqd1", "ddqd2",
    "qe1", "qe2", "dqe1", "dqe2", "ddqe1", "ddqe2", "xi1", "xi2", "dxi1", "dxi2",
    "tau_e1", "tau_e2", "u1", "u2", "tau1", "tau2",
    # extra columns: normalised EMG amplitudes, EMG channel status codes (rtexo.emg), inputs
    # that were stale this cycle (bit 0/1: drive 1/2 state, bit 2: EMG), the controller state
    # (rtexo.node.State: 3 RUNNING, 4 STOPPING, 5 STOPPED, 6 FAULT)
    "e1", "e2", "emg_status1", "emg_status2", "stale", "state",
)
INT_FIELDS = frozenset({"k", "emg_status1", "emg_status2", "stale", "state"})

# the plant's ground truth at SYNC(k): true joint state, the wearer's true torque and the drive
# torque applied over [k, k+1], and each drive's CiA 402 state (rtexo.cia402.DriveState)
TRUTH_FIELDS = ("t", "k", "q1", "q2", "dq1", "dq2", "tau_e1", "tau_e2", "tau1", "tau2",
                "drive1_state", "drive2_state")
TRUTH_INT_FIELDS = frozenset({"k", "drive1_state", "drive2_state"})
