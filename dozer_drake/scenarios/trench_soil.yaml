# The trench of scenario 2 cut against soil (beyond the paper): the cutting force grows with the
# depth below the original ground (dozer_drake.model.cutting: 100 kN/m down, 400 kN/m against the
# travel), so the load on the blade rises to about 20 kN down and 80 kN back at the trench's
# 0.2 m depth. The NMPC is not told; the compare command adds the load observer.
name: trench_soil
duration_s: 10.0
controller: nmpc
start_on_reference: true
initial_pressure_a_pa: 2.0e6
body_motion:
  speed_m_s: 1.0
  times_s: [0.0, 2.0, 2.25, 2.5, 2.75, 3.0, 3.25, 3.5, 3.75, 4.0, 4.25, 4.5, 4.75, 5.0, 5.25,
            5.5, 5.75, 6.0, 6.25, 6.5, 6.75, 7.0, 7.25, 7.5, 7.75, 8.0, 10.0]
  x_m: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  z_m: [0.0, 0.0, 0.0, 0.0, -0.0043, -0.01563, -0.03164, -0.05, -0.06836, -0.08438, -0.0957,
        -0.1, -0.1, -0.1, -0.1, -0.1, -0.1043, -0.11563, -0.13164, -0.15, -0.16836, -0.18438,
        -0.1957, -0.2, -0.2, -0.2, -0.2]
  pitch_rad: [0.0, 0.0, 0.0, 0.0, -0.00286, -0.01042, -0.02109, -0.03332, -0.04554, -0.05619,
              -0.06372, -0.06657, -0.06657, -0.06657, -0.06657, -0.06657, -0.06372, -0.05619,
              -0.04554, -0.03332, -0.02109, -0.01042, -0.00286, 0.0, 0.0, 0.0, 0.0]
reference:
  domain: space
  at: [4.0, 6.0]
  elevation_m: [0.0, -0.2]
ground:
  at_m: [0.0]
  elevation_m: [0.0]
soil:
  enabled: true
  vertical_n_per_m: 1.0e5
  horizontal_n_per_m: 4.0e5
nmpc:
  solver: !Snopt {}
