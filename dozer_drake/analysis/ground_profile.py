"""The ground along world x as a run left it, for the figures and the Meshcat scene.

The original ground is the scenario's one `ground` (which the terrain and the soil share; by
default the level z = 0 that the references are written against). A space-domain run (the machine
drives along a ground profile) leaves the ground as cut: for terrain runs the terrain's own
final heights (SimulationResult.final_ground_m), otherwise the original ground lowered along
the blade edge's logged world path by the terrain model's cut law (model.ground.cut_ground).
A time-domain run (the body stands still) leaves the original ground.
"""

from __future__ import annotations

import numpy as np

from dozer_drake.build.scenario_physics import original_ground
from dozer_drake.model import cutting
from dozer_drake.model.ground import GroundGrid, cut_ground
from dozer_drake.scenario import Scenario
from dozer_drake.simulation import SimulationResult

PROFILE_STEP_M = 0.02
"""Grid spacing of a cut profile computed from the logs: the terrain grid's default."""


def original_ground_m(scenario: Scenario, x_m) -> np.ndarray:
    """Elevation of the scenario's original (uncut) ground at world x (m): its knots, linear
    between them."""
    return cutting.ground_elevation(scenario.ground, np.asarray(x_m, dtype=float))


def ground_as_cut(result: SimulationResult,
                  x_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """World x and elevation (m) of the ground over x_range at the end of the run (see the
    module's docstring for which ground that is)."""
    scenario = result.scenario
    x_lo, x_hi = x_range
    if result.final_ground_m is not None:
        grid, _ = original_ground(scenario)
        inside = (grid.x >= x_lo) & (grid.x <= x_hi)
        return grid.x[inside], np.asarray(result.final_ground_m)[inside]
    grid = GroundGrid.spanning(x_lo, x_hi, PROFILE_STEP_M)
    heights = original_ground_m(scenario, grid.x)
    if scenario.reference.domain == "space":
        edge = result.logs["edge_position"]
        for edge_from, edge_to in zip(edge[:-1], edge[1:], strict=True):
            heights = cut_ground(grid, heights, edge_from, edge_to)
    return grid.x, heights
