# Default rig: the docking simulator as physics (issue 27): a conventional hexapod geometry
# and the nonlinear two-chamber cylinders (hal.sim.fidelity: nonlinear, PAPER §1-3 calibrated).
# config/sim-upright.yaml is the earlier default (nearly upright legs, the linear eq-6 plant),
# kept as an example rig with its figures.
# SI units throughout: m, s, V, N, rad, Hz. Channels are numbered 1-6.
name: docking simulator (simulated plant)

geometry:
  # Base joints b_n (base frame) and platform joints a'_n (platform frame), metres.
  # A conventional hexapod sized for the 1000 kg payload: base pairs at 0°, 120°, 240° ±10°
  # on r = 1.0 m, platform joints at ±50° about the same angles on r = 0.6 m, 1.0 m high;
  # legs 1.20 m at mid-stroke. `stewartd check-config` prints its figures: condition number
  # 2.25 at home, ≤ 2.6 in the soft workspace; worst platform motion per unit of leg error
  # 1.08 mm/mm and 1.27 mrad/mm (≤ 1.19 and 1.41 over the soft stroke). `stewartd workspace`
  # gives its reach (README). config/sim-upright.yaml's upright legs: 18.3, 7.49 mm/mm, 8.82 mrad/mm.
  base_joints_m:
    - [ 0.984808, -0.173648,  0.000000]
    - [ 0.984808,  0.173648,  0.000000]
    - [-0.342020,  0.939693,  0.000000]
    - [-0.642788,  0.766044,  0.000000]
    - [-0.642788, -0.766044,  0.000000]
    - [-0.342020, -0.939693,  0.000000]
  platform_joints_m:
    - [ 0.385673, -0.459627,  0.000000]
    - [ 0.385673,  0.459627,  0.000000]
    - [ 0.205212,  0.563816,  0.000000]
    - [-0.590885,  0.104189,  0.000000]
    - [-0.590885, -0.104189,  0.000000]
    - [ 0.205212, -0.563816,  0.000000]
  mid_stroke_length_m: 1.200311    # l_n0: every leg at mid-stroke at the home pose
  home:
    position_m: [0.0, 0.0, 1.0]
    orientation_rad: [0.0, 0.0, 0.0]

stroke:
  hard_limit_m: 0.140      # end stops, ±140 mm
  soft_limit_m: 0.130      # nothing beyond this is ever commanded
  park_m: -0.120           # leg output at the park position

sensors:                   # stroke_m = gain_m_per_v * volts + offset_m
  gain_m_per_v: 0.030      # 0-10 V over 300 mm: a leg on its stop (±140 mm) reads in range
  offset_m: -0.150

valves:                    # volts = polarity * (command + null_offset_v), within ±limit_v
  polarity: 1
  null_offset_v: 0.0
  limit_v: 10.0

loop:
  rate_hz: 1000
  rt_priority: 80
  require_realtime: false  # true: refuse to run without SCHED_FIFO and mlockall
  spin_s: 0.0003           # sleep to 300 µs before each deadline, then spin (≤ half the period)
  overrun_fault_ms: 50     # OVERRUN after this long behind; development VMs stall up to ~25 ms (rig PC: 10)

motion:                    # feasibility of a trajectory (PAPER §2-3)
  extend_speed_max_m_s: 0.100    # valve delivers 0.107 m/s at 10 V with no load
  retract_speed_max_m_s: 0.190   # 0.21 m/s at -10 V
  condition_max: 60
  ramp_speed_m_s: 0.020          # engage / park ramps
  preview_s: 0.1                 # built-in motions: exact ṙ, r̈ and 0.1 s of preview (docs/control.md)

pressure:                  # chamber pressure transducers (controller/law/pressure_feedback.py)
  transducers: true
  cap_area_m2: 1.96e-3
  rod_area_m2: 1.00e-3
  feedback_v_per_n: 2.75e-4    # dynamic pressure feedback: damps the 59 Hz closed-chamber
  feedback_highpass_hz: 3.0    # mode (docs/control.md); held loads pass by the high-pass (3 Hz:
                               # a held load leaks a third of what 1 Hz let out, docs/control.md)
  feedback_dead_volume_m3: 3.0e-5  # the gain scheduled with stroke by the oil stiffness

safety:
  sensor_valid_v: [0.05, 9.95]   # outside: wire break or sensor fault
  max_jump_m: 0.002              # per period since the last read; more is implausible (2 m/s)
  tracking_error_max_m: 0.010
  drift_speed_m_s: 0.002         # valves null (READY, FAULT): a leg rising faster is reported,
  drift_sink_speed_m_s: 0.005    # or sinking faster (the leakage sinks the rig 0.65-0.84 mm/s),
  drift_fault_speed_m_s: 0.020   # either way faster: LEG_DRIFT latches (heading for a stop)
  drift_time_s: 0.5              # for this long (docs/operating.md)
  park_timeout_s: 30

controller:
  law: fuzzy_mrac          # or: paper (the paper's law, literal), pid (the baseline)
  reference_model: {wn_rad_s: 15.0, zeta: 1.0}
  # fuzzy_mrac: the T-S fuzzy model-reference adaptive law (docs/control.md), tuned by
  # tools/tune_control.py --robustness on this realistic rig.
  fuzzy_mrac:
    kp_v_per_m: 2400.0          # feedback slope at e = 0 (the bounded local slope)
    kp_far_v_per_m: 4200.0      # slope of the large-error rule
    far_error_m: 0.0001         # |e| at which the two feedback rules weigh equally
    error_filter_hz: 450.0      # low-pass on the e the two rules see
    kd_v_s_per_m: 24.0          # feedback on the filtered ė
    edot_filter_hz: 32.8        # two first-order stages
    feedforward_lead_s: 0.00774 # w = ẏ_m + τ_ff·ÿ_m: leads the valve, delay and fluid lag
    prefilter: true             # r̃ = Gm⁻¹ on the feasible part of r, so y_m ≈ r
    prefilter_accel_max_m_s2: 2.0
    prefilter_speed_filter_hz: 30.0   # ṙ and r̈ low-passed: a host stream slower than the
    prefilter_accel_filter_hz: 10.0   # loop is not differentiated into valve steps
    kff_extend_v_s_per_m: 93.3  # seed of k⁺: Ap1/Ku (PAPER Table 1)
    kff_retract_v_s_per_m: 47.6 # seed of k⁻: Ap2/Ku
    kff_bounds_ratio: [0.4, 2.5]  # projection: k± within these multiples of the seeds
    bias_limit_v: 9.0           # projection: |b_i| <= this
    # Each adaptation gain is the rate of the legs' mean (what every leg shares: supply
    # pressure, oil temperature, the payload); *_differential_ratio is the share its
    # legs' differences adapt at (yaw and sway reach the legs as those, through the leak).
    gamma_ff: 1.0e7             # adaptation gain of k±
    feedforward_differential_ratio: 0.24
    feedforward_direction_ratio: 0.4  # k⁺:k⁻ learnt at this share of γ_ff (1: each on its own)
    gamma_bias: 21750.0         # adaptation gain of the bias consequents b_i
    bias_differential_ratio: 1.0  # closed chambers hold yaw and sway without the leak that
                                  # made the upright linear rig's 0.1 (config/sim-upright.yaml)
    adaptation_near_ratio: 1.0  # Γ's share at e = 0 (s₀; the far rule in full): 1, no schedule
    bias_speed_m_s: 0.000728    # the bias adapts at half rate at this (remembered) model speed
    bias_hold_s: 0.1            # the model's speed is remembered this long (decay time)
    sigma_per_s: 0.01           # σ-modification: leakage towards the seeds
    friction_extend_v: 0.92     # seed of k_c⁺: 1.5 × Kc·Fc/(Ap1·Ku) (0.61 V at Fc = 150 N)
    friction_retract_v: 1.79    # seed of k_c⁻: 1.5 × Kc·Fc/(Ap2·Ku) (1.19 V)
    friction_filter_hz: 10.0    # low-pass on c: a halt crossing w = 0 is no valve step
    friction_learn_speed_m_s: 0.01  # k_c± learn at half rate at this model speed: at speed k±
                                    # explain the lag (docs/control.md, issue 28)
    gamma_friction: 60000.0     # adaptation gain of k_c± (twice 3e4: they learn at ρ_c)
    friction_differential_ratio: 0.0097
    friction_direction_ratio: 0.4
    margin_amplitude_v: 1.0     # the margin watch: a swing of the band's command past ±1 V counts
  paper:                   # the paper's law (controller.law: paper), literal; tuned on
    kp_v_per_m: 445.0      # the ideal rig of config/paper.yaml (docs/tuning.md)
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
  backend: sim
  sim:                     # the simulated plant (hal/sim/)
    # A rig as a real one is (docs/control.md, "The simulated rig"); config/paper.yaml is
    # the paper's ideal channel.
    seed: 0                # seeds the sensor noise: runs are reproducible
    fidelity: nonlinear    # two-chamber cylinders (hal/sim/hydraulics.py, docs/control.md
                           # "The nonlinear cylinder"), the hydraulics below; or linear: PAPER eq 6
    coupling: true         # false: six independent paper cylinders (single-channel studies)
    initial_stroke_m: 0.0  # legs at rest here on open()
    sensor_noise_v: 0.000467  # Gaussian noise σ per channel, V (≈ 14 µm over the 300 mm span)
    adc_bits: 16           # 16-bit A/D, 4.6 µm a count; the DAQ example card (PCI-1710) is
                           # 12-bit, 73 µm a count: `bench robustness`'s "12-bit sensors" row
    delay_ticks: 1         # write → effect: one period (synchronous fieldbus / D/A at SYNC)
    cylinder:              # PAPER Table 1, SI units
      ku_m3_per_v_s: 2.10e-5
      kc_m5_per_n_s: 1.67e-10
      vt_m3: 3.50e-4
      mt_kg: 200.0
      beta_pa: 1.50e9
      ap_extend_m2: 1.96e-3
      ap_retract_m2: 1.00e-3
      valve_lag_s: 0.0     # first-order valve lag, s (unused with valve_bandwidth_hz)
      valve_bandwidth_hz: 40.0  # spool, second order: −90° at 40 Hz (small signal)
      valve_damping: 0.7        # of a direct-operated proportional valve with OBE
      damping_n_s_per_m: 1000.0 # viscous friction B of the cylinder
      coulomb_friction_n: 150.0 # seal friction Fc, ~1 % of the 13.7 kN stall force
      coulomb_velocity_m_s: 0.001
    hydraulics:            # fidelity: nonlinear only (docs/control.md for the sources)
      supply_pa: 7.0e6     # PAPER §1; stall force Ps·Ap1 = 13.7 kN
      relief_pa: 1.05e7
      dead_volume_cap_m3: 3.0e-5
      dead_volume_rod_m3: 3.0e-5
      internal_leakage_m3_per_pa_s: 2.0e-13
      external_leakage_m3_per_pa_s: 0.0
      valve_null_leakage_m3_s: 5.0e-6   # 0.3 L/min at Ps, both ports
      cushion_m: 0.010
      cushion_damping_n_s_per_m: 2.0e5
    platform:              # rigid body in the platform frame
      mass_kg: 1200.0      # 1000 kg payload + 200 kg moving platform (= 6 × Mt)
      com_m: [0.0, 0.0, 0.25]
      # Principal inertia about the centre of mass: a compact 1000 kg payload (a steel
      # docking-mechanism mock-up, radius of gyration ~0.25 m) on a 200 kg plate of r = 0.6 m.
      # Yaw inertia is what limits the paper's yaw motions: with Table 1's leakage Kc every
      # newton of inertial leg force costs valve flow (docs/results.md, "Limits of the paper's motions").
      inertia_kg_m2: [100.0, 100.0, 110.0]
      static_load: pose    # or home; see hal/sim/platform.py for why pose
    faults: []             # e.g. - {kind: force, channel: 1, at_s: 1.0, value: 2000.0}
