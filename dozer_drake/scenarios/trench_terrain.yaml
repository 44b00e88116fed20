# Scenario 2 with terrain-coupled body motion (beyond the paper): as `trench`, but the body's
# elevation and pitch are not generated signals: they follow the ground the blade cut, under
# tracks of 3 m contact length (dozer_drake.model.ground). The paper's previewer extrapolates the
# body's rates (eq. 17); set nmpc.previewer.kind: terrain for the terrain-aware one.
name: trench_terrain
duration_s: 10.0
controller: nmpc
start_on_reference: true
body_motion:
  speed_m_s: 1.0
  times_s: [0.0]
  x_m: [0.0]
  z_m: [0.0]
  pitch_rad: [0.0]
  terrain:
    enabled: true
ground:
  at_m: [0.0]
  elevation_m: [0.0]
plant:
  undercarriage:
    track_length_m: 3.0
reference:
  domain: space
  at: [4.0, 6.0]
  elevation_m: [0.0, -0.2]
nmpc:
  solver: !Snopt {}
  previewer:
    kind: paper
