"""The soil's cutting force on the blade edge as functions (numpy, no Drake types), for the
SoilCuttingLoad system (dozer_drake.systems.soil) and its tests.

The paper tests its NMPC against a constant 20 kN pulling the blade down (Fig. 8) and notes that
a blade in the ground meets resisting forces. This law replaces that constant by the simplest
one with the right structure: both components proportional to how deep the edge is below the
original (uncut) ground, the horizontal one resisting forward travel. Its coefficients are
parameters (dozer_drake.parameters.SoilParams), the original ground is the scenario's
(dozer_drake.scenario.GroundProfile: any object with its knots `at_m`, `elevation_m`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: the model does not depend on the scenario module
    from dozer_drake.parameters import SoilParams
    from dozer_drake.scenario import GroundProfile

STANDSTILL_BAND_M_S = 0.05
"""Forward speed over which the horizontal cutting resistance builds up, as tanh(v / this): the
soil's resistance opposes sliding, so it vanishes at standstill and is 76 % developed at
0.05 m/s, 96 % at 0.1 m/s (a dozer pushes at 0.5-1.5 m/s)."""


def ground_elevation(ground: GroundProfile, x_m):
    """Elevation of the original ground at world x (m): linear between the knots, held beyond."""
    return np.interp(x_m, ground.at_m, ground.elevation_m)


def cut_depth(ground: GroundProfile, x_m, z_m):
    """Depth of the edge at world [x, z] below the original ground (m): max(0, ground(x) - z).

    The ramp is exact, not smoothed: the force it makes is continuous in the state (only its
    slope jumps where the edge meets the ground), which an error-controlled integrator crosses
    with no special treatment.
    """
    return np.maximum(ground_elevation(ground, x_m) - z_m, 0.0)


def cutting_force(params: SoilParams, depth_m, forward_speed_m_s):
    """World-frame [f_x, f_z] on the edge (N), shape (..., 2), for a depth of cut (m, clipped at
    zero) and the machine's forward speed (m/s):

        f_z = -k_vertical * depth                                  (pulls the edge down)
        f_x = -k_horizontal * depth * tanh(speed / STANDSTILL_BAND_M_S)  (resists travel)
    """
    depth = np.maximum(np.asarray(depth_m, dtype=float), 0.0)
    direction = np.tanh(np.asarray(forward_speed_m_s, dtype=float) / STANDSTILL_BAND_M_S)
    f_x = -params.horizontal_n_per_m * depth * direction
    f_z = -params.vertical_n_per_m * depth * np.ones_like(direction)
    return np.stack(np.broadcast_arrays(f_x, f_z), axis=-1)
