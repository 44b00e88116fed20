# The open-loop plant with the PD test law on joint 1, machine standing still.
# The blade rises to 0.06 rad, drops to -0.03 rad and returns to 0 by 5 s; the last second
# shows it settling. Parameters not given here take their defaults (dozer_drake/parameters.py);
# a run writes every value it used to its scenario.yaml.
name: plant_stationary
controller: test_law
duration_s: 6.0
initial_theta1_rad: 0.0
test_law:
  times_s: [0.0, 1.5, 3.5, 5.0]
  theta1_rad: [0.0, 0.06, -0.03, 0.0]
  kp_per_rad: 18.0
  kd_s_per_rad: 0.0
# The test law's joint steps move the blade fast: at the default accuracy (1e-4) RK3 misses a
# runge_kutta5 1e-9 reference by 1.9e-6 m of edge, at 3e-5 by 5.8e-7 m (1.5x the steps), inside
# the plant-accuracy bound of 1e-6 m (`python -m dozer_drake.apps.speed --accuracy`).
# With the spool's rate scaled to order one (SpoolValve, fewer steps at a setting) 3e-5 gave
# 1.3e-6 m; 1.5e-5 (the error about proportional to the setting).
simulator:
  integration_scheme: runge_kutta3
  accuracy: 1.5e-5
  max_step_size: 0.01
  use_error_control: true
