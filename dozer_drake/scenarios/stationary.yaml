# Paper scenario 1 (Sec. V, Fig. 5): the body stands still and the NMPC drives the blade down
# and up along a smooth world-frame elevation trajectory (time domain), 15 cm deep, over 10 s.
name: stationary
duration_s: 10.0
controller: nmpc
start_on_reference: true
body_motion:
  times_s: [0.0]
  x_m: [0.0]
  z_m: [0.0]
  pitch_rad: [0.0]
reference:
  domain: time
  at: [0.0, 1.0, 4.0, 6.0, 9.0, 10.0]
  elevation_m: [0.03, 0.03, -0.12, -0.12, 0.03, 0.03]
nmpc:
  solver: !Snopt {}
