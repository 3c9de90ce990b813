# Example rig file: the docking simulator on CANopen-style analog I/O modules (python-can).
# Copy to /etc/stewartd/rig.yaml and enter the rig's own calibration.
# SI units throughout: m, s, V, N, rad, Hz. Channels are numbered 1-6.
name: docking simulator (CAN I/O)

geometry:
  # Base joints b_n (base frame) and platform joints a'_n (platform frame), metres.
  # Pairs at 0°, 120°, 240°: base ±20° on r = 0.90 m, platform ±30° on r = 0.60 m, 2.0 m
  # high. Long, nearly upright legs keep the paper's yaw ±20° at 0.5 Hz (PAPER §6, Figs
  # 17-19) inside 31 mm of stroke and 0.087 m/s of leg speed; condition number 18 at home.
  base_joints_m:
    - [ 0.845723, -0.307818,  0.000000]
    - [ 0.845723,  0.307818,  0.000000]
    - [-0.156283,  0.886327,  0.000000]
    - [-0.689440,  0.578509,  0.000000]
    - [-0.689440, -0.578509,  0.000000]
    - [-0.156283, -0.886327,  0.000000]
  platform_joints_m:
    - [ 0.519615, -0.300000,  0.000000]
    - [ 0.519615,  0.300000,  0.000000]
    - [ 0.000000,  0.600000,  0.000000]
    - [-0.519615,  0.300000,  0.000000]
    - [-0.519615, -0.300000,  0.000000]
    - [-0.000000, -0.600000,  0.000000]
  mid_stroke_length_m: 2.026427    # l_n0: every leg at mid-stroke at the home pose
  home:
    position_m: [0.0, 0.0, 2.0]
    orientation_rad: [0.0, 0.0, 0.0]

stroke:
  hard_limit_m: 0.140      # end stops, ±140 mm
  soft_limit_m: 0.130      # nothing beyond this is ever commanded
  park_m: -0.120           # leg output at the park position

sensors:                   # stroke_m = gain_m_per_v * volts + offset_m, per channel
  # 0-10 V over ~300 mm, past the stops (±140 mm): a leg resting on a stop reads in range
  gain_m_per_v: [0.03001, 0.02999, 0.03000, 0.03002, 0.02998, 0.03000]
  offset_m: [-0.1503, -0.1498, -0.1500, -0.1501, -0.1499, -0.1502]

valves:                    # volts = polarity * (command + null_offset_v), within ±limit_v
  polarity: 1
  null_offset_v: [0.03, -0.02, 0.00, 0.05, -0.04, 0.01]   # measured at zero flow
  limit_v: 10.0

loop:
  rate_hz: 1000
  rt_priority: 80
  require_realtime: true   # on the rig PC: refuse to run without SCHED_FIFO and mlockall
  cpu: 1                   # the isolated core
  spin_s: 0.0003           # sleep to 300 µs before each deadline, then spin (≤ half the period)
  overrun_fault_ms: 10     # behind schedule this long: OVERRUN fault, at any rate

motion:                    # feasibility of a trajectory (PAPER §2-3)
  extend_speed_max_m_s: 0.100    # valve delivers 0.107 m/s at 10 V with no load
  retract_speed_max_m_s: 0.190   # 0.21 m/s at -10 V
  condition_max: 60
  ramp_speed_m_s: 0.020          # engage / park ramps

safety:
  sensor_valid_v: [0.05, 9.95]   # outside: wire break or sensor fault
  max_jump_m: 0.002              # per period since the last read; more is implausible (2 m/s)
  tracking_error_max_m: 0.010
  park_timeout_s: 30

controller:
  law: fuzzy_mrac          # or: paper, pid; fuzzy_mrac's gains: the defaults (docs/control.md)
  reference_model: {wn_rad_s: 15.0, zeta: 1.0}
  # Starting point: the gains tuned on the simulated rig (docs/tuning.md); retune on the rig.
  paper:                   # the paper's law: u = sat(Kp·(r − y) + Kc·f(Ke·e, Kė·ė)), e = y_m − y
    kp_v_per_m: 445.0
    ke_per_m: 46500.0      # 129 µm of error reaches the edge of the fuzzy domain (±6)
    kedot_s_per_m: 42.6
    kc_v: 4.0              # |u_c| <= 6·Kc: the FIS alone can drive the valve to its limit
    edot_filter_hz: 194.0
  pid:                     # the paper's comparator, tuned by the same search
    kp_v_per_m: 5950.0
    ki_v_per_m_s: 85.8
    kd_v_s_per_m: 26.2
    d_filter_hz: 39.3
    i_limit_v: 10.0
  channel_overrides: {}

hal:
  backend: can
  can:                       # CANopen through python-can (docs/can.md)
    interface: socketcan     # any python-can interface: socketcan, pcan, kvaser, ...
    channel: can0
    bitrate: 1000000         # bus load at 1 kHz: 49 % nominal, 59 % worst case (logged at open)
    preset: cia401           # node 1 analog inputs TPDO2/3, node 2 analog outputs RPDO2/3 and
                             # the hydraulic enable (digital output bit 0) in RPDO1
    sync_cob_id: 0x080       # SYNC every tick, after the RPDOs
    configure_pdos: true     # by SDO at open: PDO mapping, transmission type 1, unused PDOs off, heartbeat
    guard_outputs: true      # the output nodes consume our heartbeat and null the valves without it:
    host_heartbeat_period_s: 0.01    # sent from the loop's tick
    # host_heartbeat_timeout_s: 0.03 # consumer time (0x1016); default 3 x the heartbeat
    # rpdo_deadline_s: 0.01          # RPDO event timer (0x140x:05); default 10 ms
    # nodes: [{node_id: 2, role: output, name: ..., vendor_id: 0x..., product_code: 0x...}]
    #                                # identity checked at open where given (0x1018)
    heartbeat_period_s: 0.1
    heartbeat_timeout_s: 0.3
    stale_ticks: 3           # a TPDO missing 3 ticks in a row is a fault
    # pressures: twelve chamber pressure transducers in TPDOs (pressure.transducers: true;
    #   cap sides of legs 1-6, then rod sides): docs/can.md, "Chamber pressures"
    # Any of nodes, inputs, outputs, safety_output, sdo_writes replaces the preset's, e.g.
    # inputs:
    #   - {cob_id: 0x281, offset: 0, size: 2, signed: true, scale_v: 0.00030519, index: 0x6401, subindex: 1}
