# Paper's load test (Sec. V, Fig. 8): scenario 1's trajectory with a constant 20 kN force
# pulling the blade edge down, unknown to the NMPC (its model has tau_ext = 0).
name: load
duration_s: 10.0
controller: nmpc
start_on_reference: true
initial_pressure_a_pa: 5.0e6
body_motion:
  times_s: [0.0]
  x_m: [0.0]
  z_m: [0.0]
  pitch_rad: [0.0]
reference:
  domain: time
  at: [0.0, 1.0, 4.0, 6.0, 9.0, 10.0]
  elevation_m: [0.03, 0.03, -0.12, -0.12, 0.03, 0.03]
edge_load:
  downward_force_n: 20000.0
  start_s: 0.0
  ramp_s: 0.0
nmpc:
  solver: !Snopt {}
