# The paper's steel beam (Table 1; Figs. 4, Table 4). SI units; the paper's values in comments.
# Decisions on the paper's inconsistencies: docs/reproduction.md.
name: steel-beam
description: 3.3-ft steel beam, 3 in x 0.032 in, cantilevered from the motor shaft
beam:
  length: 1.0033        # 39.5 in
  EI: 0.7060            # 246.0 lbf·in²
  rho: 0.4792           # 6.95e-5 lbf·s²/in² per in. The paper's "0.124 kg/m" is wrong: 3 in x 0.032 in steel
                        # is 0.486 kg/m and only 0.479 gives Table 4's 0.67 / 4.23 / 11.8 Hz.
  h: 4.064e-4           # 0.016 in, half of the 0.032 in thickness (Eq. 22)
  gauges: [0.0, 0.22, 0.5]   # root, 22 % and mid-span (Fig. 1)
model:
  n_modes: 3            # the paper's reduced model: rigid angle + 3 cantilever modes
  coupling: decoupled   # "grounding the last n terms in the first row of the mass matrix"
motor:                  # TRW Globe D-300 motor and gear train (Table 1)
  k_t: 0.023162         # 0.205 in·lbf/A
  k_b: 0.031            # V·s/rad
  R_a: 3.7              # ohm
  L_a: 0.010            # 10 mH (the text's L_a/R_a = 2.56 ms would be 9.5 mH)
  I_m: 4.0223e-6        # 3.56e-5 lbf·in·s²
  N_g: 941
  c_v: 7.7622e-6        # "4 % of the back-EMF term": 0.04·k_t·k_b/R_a, N·m·s/rad at the motor shaft
signal_chain:
  c_p: 0.17             # machine units per rad (Table 1; includes the x20 pot amplifier)
  c_s: [2.64, 2.64, 2.64]   # V per strain at the bridge (Table 1; = G·e_i/4 = 2.644)
  gauge_factor: 2.115
  bridge_excitation: 5.0    # e_i, V
  pot_gain: 20
  strain_gain: 100
  motor_gain: 2.7
  machine_unit: 10.0    # V per machine unit (EAI 2000: "one-tenth of the actual units")
controller:
  # The default law (--gains design): Table 2's weights (paper.weights, --gains table2) with the
  # root strain's weight raised from 1e-4 to 1e5. Table 2's 1e-6-relative strain weights buy the
  # first mode no damping (0.00 % with all strains on the model), so the default slew showed
  # nothing of Fig. 4 (210-297 µε residual either way). 1e5 is the smallest decade that gives the
  # first mode >= 15 % with strain feedback on the design model (17.0 %; 1e4: 5.2 %), and it
  # repeats Table 3's pattern of signs (root +, 0.22l +, mid-span -: g = -14.82, 356.5, 167.6,
  # -105.7). On the simulated rig (labrig slew --virtual) all strains leave 37 µε of residual
  # against 212 µε with the angle alone (docs/reproduction.md).
  Q: [1.0e+2, 1.0e+5, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6]
  R: 2718.0
  # Inferred (docs/reproduction.md): Table 3's angle gain is s·sqrt(Q11/R) with s = 14.82/0.19181.
  weight_scale: 77.26
  slew_angle: 0.785398  # 45°
  slew_time: 1.5        # s (Fig. 4)
  # Eq. 30's H: the paper's is rank 4 (identity: angle and all strains at rest at t_f). In the live
  # loop that law is fragile (huge strain gains near t_f meet backlash, noise and 6 truth modes;
  # docs/slew.md), so labrig brings the angle to the target at t_f: --terminal all for the paper's.
  H: angle
  rate_cutoff_hz: 5.0   # ė bandwidth: rates only where the 3-mode model holds (spillover guard)
  feedback: all
  torque_shaping:
    constant: -6.5      # Table 3
limits:
  soft_angle: [-0.174533, 0.959931]          # -10° .. 55°
  limit_switch_angle: [-0.261799, 1.047198]  # -15° .. 60°
  motor_voltage: 27.0   # ±10 V analog output x 2.7 amplifier
  limit_cycle_window: 3.0    # s: the limit_cycle interlock stops a run whose command sat on the clamp
  limit_cycle_fraction: 0.5  # for half of the last 3 s (a slew's start sits there up to ~1.1 s)
bias_removal:             # the gauges' zero offsets at rest, measured before arming (labrig slew)
  samples: 500            # 0.5 s at 1 kHz: long enough to see the beam's slow swing
  max_noise: 1.0e-5       # strain (10 µε): largest σ of a gauge at rest
  max_drift: 5.0e-6       # strain (5 µε): largest spread of the window's 5 block means
paper:                  # the paper's numbers: for comparison, and for --gains paper / table2
  gains: [-14.82, 185.20, 44.99, -25.43]     # Table 3
  # Table 2: Q = diag[1e8, 1e2, 1, 1, 1, 1, 1, 1] x 1e-6 on (e, ė); R = 2.718e3 (--gains table2)
  weights: {Q: [1.0e+2, 1.0e-4, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6, 1.0e-6], R: 2718.0}
  analysis_angle:   {frequency_hz: [0.67, 4.23, 11.8], damping_percent: [0.0, 0.0, 0.0]}   # Table 4
  analysis_all:     {frequency_hz: [0.59, 4.14, 11.8], damping_percent: [6.40, 5.89, 2.27]}
  experiment_angle: {frequency_hz: [0.61, 4.18], damping_percent: [2.61, 1.05]}
  experiment_all:   {frequency_hz: [0.55, 3.93], damping_percent: [17.5, 2.98]}
sim:                    # the simulated rig (labrig.sim; keys and units in labrig/config/sim.py)
  seed: 1
  truth_modes: 6        # more modes than the 3-mode design model: spillover is real
  modal_damping: [0.003]     # structural ζ of every truth mode
  motor: {armature_current: true, gear_drag: true, brake_torque: 20.0}   # brake: N·m at the output
  backlash: {enabled: true, gap: 0.0035}     # rad at the output shaft (0.2°), plastic tooth impacts
  friction: {enabled: true, torque: 1.0}     # Coulomb N·m at the output shaft (≈ 0.17 V of armature)
  drag: {enabled: true, Cd: 1.98, width: 0.0762, kc_coefficient: 8.0}   # 3-in-wide flat plate broadside to the flow; oscillatory-flow C_d
  true_c_p: 0.1734      # MU/rad; the nominal 0.17 is what calibration starts from
  true_c_s: [2.70, 2.58, 2.66]               # V/strain at the bridge (nominal 2.64)
  offsets: [0.012, 0.031, -0.022, 0.017]     # V at the ADC: pot, root, 0.22l, 0.5l
  noise: [0.001, 0.0005, 0.0005, 0.0005]     # σ, V at the ADC
  drift: [0.0005, 0.002, 0.002, 0.002]       # σ of the slow amplifier drift, V
  drift_time: 120.0     # s
