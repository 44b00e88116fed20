"""The Meshcat scene's geometry (visualization.py) and the ground as a run left it
(ground_profile.py), against hand-built paths and the terrain system's own state."""

import numpy as np
from pydrake.geometry import Meshcat

from dozer_drake.analysis import visualization
from dozer_drake.analysis.ground_profile import ground_as_cut, original_ground_m
from dozer_drake.build.scenario_physics import original_ground
from dozer_drake.loading import load_scenario
from dozer_drake.model.ground import cut_ground
from dozer_drake.simulation import SimulationResult, simulate


def test_ribbon_is_the_path_widened_across_its_direction():
    x = np.linspace(0.0, 4.0, 1000)
    path = np.column_stack([x, -0.1 * x])  # a straight slope
    vertices, faces = visualization.ribbon_mesh(path, y_m=-2.2, width_m=0.06, max_points=100)
    pairs = vertices.T.reshape(-1, 2, 3)
    assert len(pairs) <= 101 and faces.max() == vertices.shape[1] - 1
    np.testing.assert_allclose(vertices[1], -2.2)
    # Each pair straddles the path, width apart, perpendicular to it (in the x-z plane).
    middle = pairs.mean(axis=1)[:, [0, 2]]
    np.testing.assert_allclose(middle[:, 1], -0.1 * middle[:, 0], atol=1e-12)
    across = pairs[:, 1, [0, 2]] - pairs[:, 0, [0, 2]]
    np.testing.assert_allclose(np.linalg.norm(across, axis=1), 0.06)
    np.testing.assert_allclose(across @ np.array([1.0, -0.1]), 0.0, atol=1e-12)
    np.testing.assert_allclose(middle[[0, -1]], path[[0, -1]], atol=1e-12)  # ends kept


def test_a_still_path_is_drawn_as_a_square_mark():
    vertices, faces = visualization.ribbon_mesh(np.tile([[1.0, 0.5]], (50, 1)), -2.2, 0.05)
    assert vertices.shape == (3, 4) and faces.shape == (3, 2)
    np.testing.assert_allclose(np.ptp(vertices[[0, 2]], axis=1), [0.05, 0.05])


def test_ground_meshes_follow_the_profile_with_a_section_below_it():
    x = np.linspace(-5.0, 10.0, 301)
    z = np.minimum(0.0, -0.2 + 0.05 * np.abs(x - 5.0))
    meshes = visualization.ground_meshes(x, z, y_range_m=(-2.0, 3.0), depth_m=0.6)
    surface, _ = meshes["surface"]
    section, faces = meshes["section"]
    np.testing.assert_allclose(surface[2, 0::2], z)
    np.testing.assert_allclose(surface[2, 1::2], z)
    np.testing.assert_allclose(surface[1, 0::2], -2.0)
    np.testing.assert_allclose(surface[1, 1::2], 3.0)
    np.testing.assert_allclose(section[1], -2.0)  # the face towards the camera
    np.testing.assert_allclose(section[2, 0::2], z)
    np.testing.assert_allclose(section[2, 1::2], -0.8)
    assert faces.shape == (3, 2 * 300)


def _result_with_edge_path(scenario, edge_x, edge_z) -> SimulationResult:
    n = len(edge_x)
    logs = {"time": np.linspace(0.0, scenario.duration_s, n),
            "edge_position": np.column_stack([edge_x, edge_z]),
            "body_pose": np.column_stack([np.asarray(edge_x) - 3.15, np.zeros(n), np.zeros(n)])}
    return SimulationResult(scenario, logs, wall_time_s=0.0, integrator_steps=0)


def test_space_domain_ground_is_the_original_ground_lowered_along_the_edge_path():
    scenario = load_scenario("trench", overrides={"soil.enabled": True,
                                                  "ground.at_m": [0.0, 20.0],
                                                  "ground.elevation_m": [0.0, 0.2]})
    edge_x = np.linspace(3.0, 9.0, 301)  # 2 cm per sample: every move sweeps a grid point
    edge_z = -0.15 * np.sin(np.pi * (edge_x - 3.0) / 6.0)
    x, z = ground_as_cut(_result_with_edge_path(scenario, edge_x, edge_z), (-2.0, 14.0))
    original = np.clip(0.01 * x, 0.0, None)  # the ground's: 0 up to x = 0, 0.2 m at x = 20
    np.testing.assert_allclose(original_ground_m(scenario, x), original, atol=1e-12)
    swept = (x >= 3.0) & (x <= 9.0)
    expected = np.where(swept, np.minimum(original, np.interp(x, edge_x, edge_z)), original)
    np.testing.assert_allclose(z, expected, atol=1e-12)
    assert z.min() < -0.14


def test_time_domain_ground_is_the_original_ground():
    scenario = load_scenario("stationary")
    result = _result_with_edge_path(scenario, np.full(11, 3.15), np.linspace(0.03, -0.12, 11))
    x, z = ground_as_cut(result, (-5.0, 5.0))
    np.testing.assert_allclose(z, 0.0)
    assert x[0] == -5.0 and np.isclose(x[-1], 5.0)


def test_terrain_ground_is_the_terrain_systems_final_state():
    scenario = load_scenario("trench_terrain", overrides={"duration_s": 1.5,
                                                          "reference.at": [3.3, 4.5]})
    result = simulate(scenario)
    grid, heights = original_ground(scenario)
    assert result.final_ground_m.shape == heights.shape
    assert result.final_ground_m.min() < -0.1  # the blade cut
    # The terrain cut its ground every 10 ms (= log_period_s) along the edge's path, up to the
    # last event before the end: the same cut law over the logged samples gives the same ground.
    edge = result.logs["edge_position"]
    for edge_from, edge_to in zip(edge[:-2], edge[1:-1], strict=True):
        heights = cut_ground(grid, heights, edge_from, edge_to)
    np.testing.assert_allclose(result.final_ground_m, heights, atol=1e-12)
    x, z = ground_as_cut(result, (0.0, 8.0))
    inside = (grid.x >= 0.0) & (grid.x <= 8.0)
    np.testing.assert_array_equal(z, result.final_ground_m[inside])
    np.testing.assert_array_equal(x, grid.x[inside])


def test_the_scene_has_the_ground_and_the_paths():
    scenario = load_scenario("trench")
    edge_x = np.linspace(3.15, 13.15, 101)
    result = _result_with_edge_path(scenario, edge_x, np.interp(edge_x, [4, 6], [0, -0.2]))
    meshcat = Meshcat()
    visualization.prepare_scene(meshcat, scenario)
    paths = visualization.draw_run(meshcat, result)
    for path in paths + [f"{paths[0]}/surface", f"{paths[0]}/section"]:
        assert meshcat.HasPath(path), path
    assert {p.rsplit("/", 1)[1] for p in paths} == {"ground", "blade_edge_path",
                                                     "desired_edge_path", "body_origin_path"}


def test_saved_recording_carries_the_seek_script(tmp_path):
    meshcat = Meshcat()
    html = visualization.save_recording_html(meshcat, tmp_path / "meshcat.html").read_text()
    assert html.count(visualization.SEEK_SCRIPT) == 1
    assert html.index(visualization.SEEK_SCRIPT) < html.rindex("</body>")
