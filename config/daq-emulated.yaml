# The DAQ rig of config/daq.yaml on emulated cards: `stewartd emulate daq` puts the simulated
# plant behind an emulated PCI-1710 + PCI-1723 (shared files in /dev/shm) and the backend loads
# the emulated comedilib (build/libcomedi_emu.so, built by `make daq-emulator` or by the
# emulator itself). Then `stewartd run --config config/daq-emulated.yaml` runs the daemon on
# the real DAQ code path; `make run-daq-emulated` does both.
# SI units throughout: m, s, V, N, rad, Hz. Channels are numbered 1-6.
name: docking simulator (emulated DAQ cards)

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
  require_realtime: false  # the emulator shares this machine's cores
  overrun_fault_ms: 100    # OVERRUN after this long behind; development VMs stall up to ~25 ms (rig PC: 10)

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
  daq:
    library: build/libcomedi_emu.so       # the emulated card, not the system comedilib
    device: /dev/shm/stewartd-daq-pci1710  # sensors: emulated PCI-1710, 12-bit A/D
    ao_device: /dev/shm/stewartd-daq-pci1723  # valves: emulated PCI-1723, 16-bit D/A
    ai_subdevice: 0
    ao_subdevice: 0
    ai_channels: [0, 1, 2, 3, 4, 5]
    ao_channels: [0, 1, 2, 3, 4, 5]
    ai_range_v: [0.0, 10.0]
    ao_range_v: [-10.0, 10.0]
    aref: ground
    probe_channel: 15                     # tied to AIGND (the emulator does): the open-wire check
    transfer: split
    safety_output: {subdevice: 1, channel: 0}     # PCI-1723 DIO 0: hydraulic enable (the loop drives it)
    heartbeat_output: {subdevice: 1, channel: 1}  # PCI-1723 DIO 1; the emulator models the watchdog relay
