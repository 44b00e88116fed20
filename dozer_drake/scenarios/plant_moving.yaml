# The same PD test law as plant_stationary, with the machine driving forward at 1 m/s and
# dropping into a trench from 2.5 s: the body descends 0.1 m and pitches 0.05 rad nose down
# by 4 s. The body's motion disturbs the arm through the plant's inertial coupling; the
# test law tracks the joint angle only, so the blade edge's world elevation follows the body.
name: plant_moving
controller: test_law
duration_s: 6.0
initial_theta1_rad: 0.0
body_motion:
  # Two knots: a smooth S-curve between them (zero rates at both), the pose held before and
  # after, so the body is level until 2.5 s and settled in the trench from 4 s.
  times_s: [2.5, 4.0]
  x_m: [0.0, 0.0]
  z_m: [0.0, -0.1]
  pitch_rad: [0.0, -0.05]
  speed_m_s: 1.0
test_law:
  times_s: [0.0, 1.5, 3.5, 5.0]
  theta1_rad: [0.0, 0.06, -0.03, 0.0]
  kp_per_rad: 18.0
  kd_s_per_rad: 0.0
# The test law's joint steps move the blade fast: at the default accuracy (1e-4) RK3 misses a
# runge_kutta5 1e-9 reference by 2.4e-6 m of edge, at 3e-5 by 8.2e-7 m (1.4x the steps), inside
# the plant-accuracy bound of 1e-6 m (`python -m dozer_drake.apps.speed --accuracy`).
# With the spool's rate scaled to order one (SpoolValve, fewer steps at a setting) 3e-5 gave
# 1.3e-6 m; 1.5e-5 (the error about proportional to the setting).
simulator:
  integration_scheme: runge_kutta3
  accuracy: 1.5e-5
  max_step_size: 0.01
  use_error_control: true
