# A tiny sweep for the tests and a first look: 4 samples x 2 laws of 2.6-s slews of the solar
# panel (t_f 0.5 s, so ERA has the 2 s of free decay it needs for the first mode).
rig: solar-panel
target_deg: 10
t_f: 0.6
duration: 2.6
samples: 4
seed: 7
laws:
  - {name: design}
  - {name: paper, gains: paper}
parameters:
  - {key: beam.EI, distribution: normal, std: 0.1}
  - {key: sim.backlash.gap, distribution: log-uniform, low: 0.5, high: 2.0}
  - {key: sim.true_c_s, distribution: uniform, low: 0.95, high: 1.05}
