# The paper's two closed-loop scenarios with the NMPC's prediction model off the plant, for the
# paper's configuration and with the load observer (offset-free NMPC, measured body pitch in
# the model's gravity). Every factor is uniform over the range and applies to the model's copy
# of the machine (scenario field model.*); the plant keeps the datasheet values.
#   dozer-drake sweep realistic --out out/realistic
#
# The measurement side is in every run: the datasheet sensors (their noise seeded per sample,
# the joint angle and the pitch fused with their gyros as the controller reads them by default,
# the IMU's pitch offset drawn within its calibrated accuracy), a 10 ms measurement (CAN) delay
# and a 20 ms valve dead time, compensated by the NMPC.
name: realistic
scenarios: [trench, stationary]
variants:
  paper: {}
  observer: {estimator.enabled: true, nmpc.model.use_body_pitch: true}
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
sample_seed_path: sensors.seed
samples: 100
seed: 2026
