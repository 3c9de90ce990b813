# Example rig file: the docking simulator on Advantech cards through comedilib: a PCI-1710
# (12-bit A/D) reads the sensors, a PCI-1723 (16-bit D/A) drives the valves.
# Copy to /etc/stewartd/rig.yaml and enter the rig's own calibration.
# SI units throughout: m, s, V, N, rad, Hz. Channels are numbered 1-6.
name: docking simulator (DAQ card)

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
  fuzzy_mrac:
    adaptation_dead_zone_m: 7.4e-5  # one count of the 12-bit card (73 µm): k± and k_c± learn
                                    # from errors beyond it only (docs/control.md)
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
  backend: daq
  daq:                       # resolution and range tables are read from the cards at open
    library: libcomedi.so.0  # the system's comedilib (Debian: libcomedi0)
    device: /dev/comedi0     # sensors: PCI-1710, 12-bit A/D
    ao_device: /dev/comedi1  # valves: PCI-1723, 16-bit D/A (null: the same device)
    ai_subdevice: 0
    ao_subdevice: 0
    ai_channels: [0, 1, 2, 3, 4, 5]
    ao_channels: [0, 1, 2, 3, 4, 5]
    ai_range_v: [0.0, 10.0]  # PCI-1710 range index 5
    ao_range_v: [-10.0, 10.0]
    aref: ground             # single-ended: a pull-down on every input (docs/operating.md)
    probe_channel: 15        # a spare input tied to AIGND at the connector: the open-wire check
    ai_samples: 1            # 2: convert each channel twice, keep the second (mux settling)
    transfer: split          # one instruction list for the reads, one for the writes
    # The PCI-1723's DIO 0-7 switch to outputs together, all low; wire no input there.
    safety_output: {subdevice: 1, channel: 0}     # DIO 0: hydraulic enable, high = pressure (the loop drives it)
    heartbeat_output: {subdevice: 1, channel: 1}  # DIO 1: 500 Hz to the watchdog relay (docs/operating.md)
    watchdog: heartbeat      # none: no watchdog relay fitted, on purpose
