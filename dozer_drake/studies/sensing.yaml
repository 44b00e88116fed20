# The machine-control kits against each other (issue 20): the `realistic` study's model
# mismatch, delays and IMU pitch offset, with the load observer and the measured pitch in the
# model (realistic's "observer" variant), read through each sensor suite. "complementary" is
# today's reading (the complementary filters of SensorParams.fusion); every other variant is the
# EKF (systems.estimator) over the suite its name says. The laser's plane is set 0.1 m below
# its receiver at the start, so that a cut 0.2 m deep stays on its 229 mm strip.
#   dozer-drake sweep sensing --out out/sensing
# Deadline off: the NMPC's solves never stop at the wall clock, so a rerun is bit for bit the
# same on a loaded machine.
name: sensing
scenarios: [trench, stationary]
variants:
  complementary: {}
  imu_only: {sensing.estimator: ekf}
  laser: {sensing.estimator: ekf, sensing.suite: laser}
  gnss_blade: {sensing.estimator: ekf, sensing.suite: gnss_blade}
  gnss_cab: {sensing.estimator: ekf, sensing.suite: gnss_cab}
parameters:
  # One factor on both keeps the inertia about the joint above m d^2 (ArmParams' check).
  - name: arm_mass_and_inertia_factor
    paths: [model.arm.mass_kg, model.arm.inertia_about_joint_kg_m2]
    distribution: uniform
    low: 0.8
    high: 1.2
    relative: true
  - name: bulk_modulus_factor
    path: model.cylinder.bulk_modulus_pa
    distribution: uniform
    low: 0.7
    high: 1.3
    relative: true
  # Coulomb, static (Stribeck) and viscous friction together: one factor keeps static above
  # Coulomb friction.
  - name: friction_factor
    paths: [model.cylinder.coulomb_friction_n, model.cylinder.static_friction_n,
            model.cylinder.viscous_friction_n_s_m]
    distribution: uniform
    low: 0.5
    high: 1.5
    relative: true
  - name: valve_flow_gain_factor
    path: model.valve.rated_flow_m3_s
    distribution: uniform
    low: 0.9
    high: 1.1
    relative: true
  # The model's valve overlaps (model_error entry valve.deadband scales every table's closed
  # travel): +-20 % is +-3 % of travel on the meter-in paths (15 %), +-2 % on the meter-out
  # paths (10 %).
  - name: deadband_factor
    path: model_error[valve.deadband]
    distribution: uniform
    low: 0.8
    high: 1.2
  # The chassis IMU's pitch offset after the installation's calibration: within +-0.05 deg,
  # half the +-0.1 deg static accuracy of the inclination sensors (BodySensorParams).
  - name: pitch_bias_rad
    path: sensors.body.pitch_bias_rad
    distribution: uniform
    low: -8.7e-4
    high: 8.7e-4
overrides:
  sensors.enabled: true
  delays.measurement_s: 0.01
  delays.valve_dead_time_s: 0.02
  delays.compensate: true
  estimator.enabled: true
  # The valve's flow gain estimated against the model (offset-free on the flow: the only
  # mismatch factor that moves the control's own share; samples 0-7, laser, stationary p95
  # 2.76 -> 2.36 mm, trench 4.70 -> 4.81 mm: docs/estimation.md).
  estimator.flow_gain.enabled: true
  nmpc.model.use_body_pitch: true
  nmpc.timing.deadline_ms: .inf
  sensing.laser.start_height_m: 0.1
sample_seed_path: sensors.seed
samples: 100
seed: 2026
