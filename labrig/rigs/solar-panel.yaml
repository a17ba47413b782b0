# The paper's solar-panel mock-up (Table 1; Figs. 5 and 7, Table 5). SI units; the paper's values in comments.
# Decisions on the paper's inconsistencies: docs/reproduction.md.
name: solar-panel
description: 12.8-ft aluminium/honeycomb solar panel, 2.1 ft x 0.13 in, cantilevered from the motor shaft
beam:
  length: 3.9014        # 12.8 ft
  EI: 328.3             # the paper's SI value. Its 1.44e5 lbf·in² would be 413.3 N·m²; 328.3 gives the
                        # Table 5 first mode (0.33 Hz), 413.3 does not (docs/reproduction.md).
  rho: 3.0897           # 0.173 lbf/in (weight per length) / g
  h: 1.651e-3           # half of the 0.13 in thickness (Eq. 22); the paper's "h = 0.13 in (0.65 cm)" is neither
  gauges: [0.0, 0.22, 0.5]
model:
  n_modes: 3
  coupling: coupled     # "this decoupling phenomenon does not occur for the solar panel"
motor:
  k_t: 0.023162         # 0.205 in·lbf/A
  k_b: 0.031
  R_a: 3.7
  L_a: 0.010
  I_m: 4.0223e-6        # 3.56e-5 lbf·in·s²
  N_g: 941
  c_v: 7.7622e-6        # 0.04·k_t·k_b/R_a
signal_chain:
  c_p: 0.17             # machine units per rad
  c_s: [2.64, 2.64, 2.64]   # V per strain at the bridge
  gauge_factor: 2.115
  bridge_excitation: 5.0
  pot_gain: 20
  strain_gain: 100
  motor_gain: 2.7
  machine_unit: 10.0
controller:
  # The default law (--gains design): Table 2's weights (paper.weights, --gains table2) with the
  # root strain's weight raised from 1 to 3e3. With Table 2's the simulated rig's residual fell
  # only from 27 to 16 µε with strain feedback (the air drag already damps the angle-only loop's
  # first mode to ~12 %). 3e3 gives the first mode 24.0 % with all strains on the design model
  # (Table 2's: 13.4 %; 1e3: 17.9 %) and on the simulated rig 5.0 µε of residual against 23 µε with
  # the angle alone (1e3: 10.0 against 25 µε) (docs/reproduction.md).
  Q: [10.0, 3.0e+3, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6]
  R: 34.7
  # Inferred (docs/reproduction.md): Table 3's angle gain is s·sqrt(Q11/R) with s = 43.48/0.53683.
  weight_scale: 80.99
  slew_angle: 0.523599  # 30°
  slew_time: 3.5        # s (Fig. 5)
  settle_time: 6.5      # s past t_f a default run lasts: the 0.3 Hz first mode needs ~2 periods
  # Eq. 30's H: the paper's is rank 4 (identity: angle and all strains at rest at t_f). In the live
  # loop that law is fragile (huge strain gains near t_f meet backlash, noise and 6 truth modes;
  # docs/slew.md), so labrig brings the angle to the target at t_f: --terminal all for the paper's.
  H: angle
  velocity_gains: true  # Eq. 43 whole: (e, ė) gains; the position-only truncation gives the panel
                        # less first-mode damping with strains than without (labrig design)
  rate_cutoff_hz: 5.0   # ė bandwidth: rates only where the 3-mode model holds (spillover guard)
  feedback: all
  torque_shaping:
    constant: -6.5      # Table 3 (Fig. 7)
limits:
  soft_angle: [-0.174533, 0.698132]          # -10° .. 40°
  limit_switch_angle: [-0.261799, 0.785398]  # -15° .. 45°
  motor_voltage: 27.0
  limit_cycle_window: 3.0    # s: the limit_cycle interlock stops a run whose command sat on the clamp
  limit_cycle_fraction: 0.5  # for half of the last 3 s (a slew's start sits there up to ~1.1 s)
bias_removal:             # the gauges' zero offsets at rest, measured before arming (labrig slew)
  samples: 500            # 0.5 s at 1 kHz: long enough to see the beam's slow swing
  max_noise: 1.0e-5       # strain (10 µε): largest σ of a gauge at rest
  max_drift: 5.0e-6       # strain (5 µε): largest spread of the window's 5 block means
paper:                  # the paper's numbers: for comparison, and for --gains paper / paper-critical / table2
  gains: [-43.48, 64.89, 117.70, 0.55]       # Table 3 (Fig. 5, 3.5 s)
  # Table 2: Q = diag[1e7, 1e6, 1, 1, 1, 1, 1, 1] x 1e-6; R = 34.7 (--gains table2)
  weights: {Q: [10.0, 1.0, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6], R: 34.7}
  critically_damped:      # Table 3's third row (Fig. 6: 30° in 4.5 s; --gains paper-critical)
    gains: [-4.35, 27.22, 39.96, 8.06]
    # Table 2: Q = diag[1e5, 1e4, 1, 1, 1, 1, 1, 1] x 1e-6; R = 34.7
    weights: {Q: [0.1, 0.01, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6], R: 34.7}
    slew_time: 4.5
  torque_shaping_constant: -6.5
  analysis_angle:   {frequency_hz: [0.33, 2.10, 6.02], damping_percent: [0.52, 2.05, 1.83]}  # Table 5
  analysis_all:     {frequency_hz: [0.30, 2.05, 6.00], damping_percent: [1.32, 2.90, 1.76]}
  experiment_angle: {frequency_hz: [0.32, 2.75], damping_percent: [4.44, 5.25]}
  experiment_all:   {frequency_hz: [0.25, 2.19], damping_percent: [15.57, 1.97]}
sim:                    # the simulated rig (labrig.sim; keys and units in labrig/config/sim.py)
  seed: 2
  truth_modes: 6
  modal_damping: [0.005]
  motor: {armature_current: true, gear_drag: true, brake_torque: 50.0}
  backlash: {enabled: true, gap: 0.0035}     # "backlash in the gear train ... allows the panel to oscillate"
  friction: {enabled: true, torque: 2.0}
  drag: {enabled: true, Cd: 1.98, width: 0.640, kc_coefficient: 8.0}   # 2.1-ft-wide panel: drag matters (Table 5: ~15x damping); oscillatory-flow C_d (labrig/config/sim.py Drag)
  true_c_p: 0.1672
  true_c_s: [2.61, 2.69, 2.57]
  offsets: [-0.008, 0.024, 0.015, -0.027]
  noise: [0.001, 0.0005, 0.0005, 0.0005]
  drift: [0.0005, 0.002, 0.002, 0.002]
  drift_time: 120.0
