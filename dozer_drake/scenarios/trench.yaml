# Paper scenario 2 (Sec. V, Figs. 6-7): the vehicle drives at 1 m/s while the blade cuts a
# trench 0.2 m deep (space-domain reference: the edge on the ground until world x = 4 m, down
# to -0.2 m at x = 6 m). From about 2.5 s the tracks (3 m contact length, the body origin at
# their middle) run into the trench, so the body descends and pitches nose-down and back.
# The body knots were generated from that ground profile (the paper's "generated signals"):
# z = mean and pitch = atan(slope) of the ground under the track ends, every 0.25 s.
name: trench
duration_s: 10.0
controller: nmpc
start_on_reference: true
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
nmpc:
  solver: !Snopt {}
