# How the solar panel's laws fare when the rig is not the model (issue 18): the paper names what
# its model leaves out — a first frequency ~10 % off (the clamp fixture), air drag (identified
# damping 2-15 x the predicted), backlash — and a calibration is never exact.
# Each law is designed on the nominal rig file; each sample's simulated rig is drawn from these.
#   labrig sweep sweeps/solar-panel-robustness.yaml            (a local cluster, every CPU)
rig: solar-panel
# target, t_f and duration: the rig file's (30°, 3.5 s, 10 s of run)
samples: 200
seed: 1
laws:
  - {name: design}                              # labrig's Eq. 43 gains
  - {name: paper, gains: paper}                 # the paper's Table 3 gains
  - {name: shaped, torque_shaping: true}        # labrig's design with torque shaping (Fig. 7)
parameters:
  # EI: first frequency ∝ √EI; σ 20 % of EI is ~10 % of the frequency
  - {key: beam.EI, distribution: normal, std: 0.2}
  # backlash: from half to twice the rig file's 0.0035-rad gap
  - {key: sim.backlash.gap, distribution: log-uniform, low: 0.5, high: 2.0}
  # drag: the steady-flow C_d from half to twice the flat plate's 1.98
  - {key: sim.drag.Cd, distribution: log-uniform, low: 0.5, high: 2.0}
  # each gauge's true c_s, σ 3 % about the rig file's (the loop arms on the nominal 2.64)
  - {key: sim.true_c_s, distribution: normal, std: 0.03}
