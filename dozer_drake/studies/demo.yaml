# A small study to try the sweep command on (about a minute on two cores): the stationary
# scenario shortened to 2 s, with the NMPC's model off the plant in arm mass and inertia, bulk
# modulus and friction, and a sampled tracking weight; the paper's configuration against the
# load observer.
#   dozer-drake sweep demo --out out/demo
name: demo
scenarios: [stationary]
overrides:
  duration_s: 2.0
variants:
  paper: {}
  observer: {estimator.enabled: true, nmpc.model.use_body_pitch: true}
parameters:
  - name: arm_mass_and_inertia_factor
    paths: [model.arm.mass_kg, model.arm.inertia_about_joint_kg_m2]
    distribution: uniform
    low: 0.8
    high: 1.2
    relative: true
  - path: model.cylinder.bulk_modulus_pa
    distribution: normal
    mean: 1.0
    std: 0.15
    clip: [0.7, 1.3]
    relative: true
  - path: model.cylinder.coulomb_friction_n
    distribution: uniform
    low: 0.5
    high: 1.5
    relative: true
  - path: nmpc.problem.q_weight
    distribution: choice
    choices: [5.0, 10.0, 20.0]
samples: 8
seed: 1
