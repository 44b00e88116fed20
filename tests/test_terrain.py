"""Terrain-coupled body motion (dozer_drake.model.ground, dozer_drake.systems.terrain; the
paper's future work of Sec. VI): the blade cutting the ground grid, the tracks' chord on it, the
undercarriage filter and its prediction, TerrainBodyMotion as a Drake system, the terrain-aware
previewer's accuracy in closed loop against eq. (17)'s, and the scenario's ground and
undercarriage fields and the initial pose they give.

Every expected value is derived here by hand: grid geometry, chord slopes, the closed-form
response of a second-order filter, finite differences of logged signals."""

import copy
import math

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from dozer_drake.build.diagram import build_diagram, find_system, set_initial_state
from dozer_drake.build.scenario_physics import initial_conditions
from dozer_drake.loading import load_scenario
from dozer_drake.model.ground import (
    GroundGrid,
    cut_ground,
    grid_ground,
    ground_height,
    predict_body_poses,
    track_pose,
)
from dozer_drake.parameters import UndercarriageParams
from dozer_drake.scenario import GroundProfile, validate_tree
from dozer_drake.simulation import simulate
from dozer_drake.systems.terrain import TerrainBodyMotion

# A coarse grid for the cutting geometry: x_i = 0.1 i, i = 0..20 (0 to 2 m).
COARSE = GroundGrid(0.0, 0.1, 21)
X = 0.1 * np.arange(21)  # the grid's abscissas, written out


# --- cut_ground --------------------------------------------------------------------------


@pytest.mark.parametrize("forward", [True, False])
def test_straight_cut_lowers_exactly_the_swept_points_to_the_path(forward):
    """Flat ground at 0, the edge going straight from (0.35, -0.10) to (1.25, -0.19): the points
    at 0.4 .. 1.2 m lie on the path, at z = -0.10 - 0.1 (x - 0.35); every other point is
    untouched. The direction of travel does not matter."""
    a, b = (0.35, -0.10), (1.25, -0.19)
    if not forward:
        a, b = b, a
    cut = cut_ground(COARSE, np.zeros(21), a, b)
    swept = np.arange(4, 13)
    np.testing.assert_allclose(cut[swept], -0.10 - 0.1 * (X[swept] - 0.35), rtol=0, atol=1e-15)
    others = np.setdiff1d(np.arange(21), swept)
    np.testing.assert_array_equal(cut[others], 0.0)


def test_cut_only_lowers_where_the_path_is_below_the_ground():
    """Ground rising as h = 0.1 x - 0.1, a level pass at z = -0.02 from x = 0.35 to 1.65: of
    the swept points 0.4 .. 1.6 m only those above -0.02 (x > 0.8 m) come down to -0.02."""
    heights = 0.1 * X - 0.1
    cut = cut_ground(COARSE, heights, (0.35, -0.02), (1.65, -0.02))
    expected = heights.copy()
    lowered = np.arange(9, 17)  # x = 0.9 .. 1.6
    expected[lowered] = -0.02
    np.testing.assert_allclose(cut, expected, rtol=0, atol=1e-15)
    assert np.all(cut <= heights)


@pytest.mark.parametrize("path", [
    ((0.35, 0.01), (1.25, 0.30)),     # above the ground all the way
    ((-1.0, -0.5), (-0.2, -0.5)),     # below it, but before the grid
    ((2.3, -0.5), (3.0, -0.5)),       # below it, but after the grid
])
def test_edge_above_or_off_the_ground_changes_nothing(path):
    ground = 0.05 * np.sin(3.0 * X) - 0.06  # some relief, within [-0.11, -0.01]
    np.testing.assert_array_equal(cut_ground(COARSE, ground, *path), ground)


def test_sub_grid_move_cuts_the_nearest_point_it_stands_over():
    """A move from x = 0.43 to 0.47 sweeps no grid point: the point the edge stands over is the
    nearest one, x = 0.5, cut to the edge's height -0.06; nothing else changes. A vertical
    plunge (no x motion) at x = 0.53 likewise cuts x = 0.5 to the plunge's depth."""
    cut = cut_ground(COARSE, np.zeros(21), (0.43, -0.05), (0.47, -0.06))
    expected = np.zeros(21)
    expected[5] = -0.06
    np.testing.assert_array_equal(cut, expected)
    cut = cut_ground(COARSE, np.zeros(21), (0.53, -0.05), (0.53, -0.08))
    expected[5] = -0.08
    np.testing.assert_array_equal(cut, expected)
    # Above the ground, it leaves the point alone.
    np.testing.assert_array_equal(cut_ground(COARSE, np.zeros(21), (0.43, 0.02), (0.47, 0.01)),
                                  np.zeros(21))


def test_sub_grid_move_cuts_to_the_edge_height_even_behind_it():
    cut = cut_ground(COARSE, np.zeros(21), (0.52, -0.05), (0.54, -0.06))
    assert cut[5] == pytest.approx(-0.06, abs=1e-15)


# --- track_pose ----------------------------------------------------------------------------


@pytest.mark.parametrize("slope", [0.0, 0.15, -0.3])
def test_track_pose_on_a_constant_slope(slope):
    """On h = 0.2 + s x the chord of any length lies on the ground: pitch = atan(s) and the
    chord's middle is the ground height at the body's x. Also through the grid's ground."""
    body_x = np.array([-1.0, 0.0, 2.5, 7.3])
    z, pitch = track_pose(lambda x: 0.2 + slope * x, body_x, 3.0)
    np.testing.assert_allclose(pitch, math.atan(slope), rtol=0, atol=1e-15)
    np.testing.assert_allclose(z, 0.2 + slope * body_x, rtol=0, atol=1e-14)
    grid = GroundGrid(-5.0, 0.02, 1001)  # -5 .. 15 m
    heights = 0.2 + slope * (-5.0 + 0.02 * np.arange(1001))
    z, pitch = track_pose(grid_ground(grid, heights), body_x, 2.6)
    np.testing.assert_allclose(pitch, math.atan(slope), rtol=0, atol=1e-12)
    np.testing.assert_allclose(z, 0.2 + slope * body_x, rtol=0, atol=1e-12)


# A trench: level at 0 up to x = 4 m, down a 1-in-2 slope to -0.3 m at x = 4.6 m, level after.
TRENCH_GRID = GroundGrid(0.0, 0.05, 201)  # 0 .. 10 m; the knots 4.0 and 4.6 are grid points
TRENCH = np.interp(0.05 * np.arange(201), [4.0, 4.6], [0.0, -0.3])


@pytest.mark.parametrize("body_x, z_rear, z_front", [
    (1.0, 0.0, 0.0),              # both ends on the level: 1 -+ 1.5 = -0.5, 2.5
    (2.8, 0.0, -0.15),            # front end at 4.3, half way down the slope
    (3.5, 0.0, -0.3),             # front end at 5.0, in the trench
    (5.8, -0.15, -0.3),           # rear end at 4.3, half way down the slope
    (7.0, -0.3, -0.3),            # both ends in the trench
])
def test_track_pitch_is_the_chord_slope_under_the_tracks(body_x, z_rear, z_front):
    """The terrain model's pitch equals the slope of the ground under the tracks: the chord
    between the track ends at body_x -+ 1.5 m, (z_front - z_rear) / 3 m, its middle the
    body's elevation."""
    z, pitch = track_pose(grid_ground(TRENCH_GRID, TRENCH), body_x, 3.0)
    assert float(pitch) == pytest.approx(math.atan((z_front - z_rear) / 3.0), abs=1e-12)
    assert float(z) == pytest.approx(0.5 * (z_front + z_rear), abs=1e-12)


def test_ground_height_is_linear_between_points_and_held_beyond():
    assert ground_height(TRENCH_GRID, TRENCH, 4.3) == pytest.approx(-0.15, abs=1e-12)
    assert ground_height(TRENCH_GRID, TRENCH, -3.0) == 0.0
    assert ground_height(TRENCH_GRID, TRENCH, 25.0) == pytest.approx(-0.3, abs=1e-15)


# --- The undercarriage filter and its prediction -------------------------------------------

W = 2 * math.pi * 3.0  # the default undercarriage frequency (3 Hz)
FLAT = GroundGrid(-5.0, 0.02, 2251)  # -5 .. 40 m, as the default ground grid
OFFSETS = np.array([0.013, 0.04, 0.1, 0.25, 0.4, 1.0])


@pytest.mark.parametrize("level", [0.0, -0.07])
def test_prediction_on_flat_ground_from_rest_stays_at_rest(level):
    poses = predict_body_poses(FLAT, np.full(FLAT.n, level), 3.0, W, 1.0,
                               [level, 0.0, 0.0, 0.0], 1.2, 0.8, OFFSETS)
    np.testing.assert_allclose(poses[:, 0], 1.2 + 0.8 * OFFSETS, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(poses[:, 1], level)
    np.testing.assert_array_equal(poses[:, 2], 0.0)


@pytest.mark.parametrize("level", [0.0, -0.07])
def test_prediction_from_an_offset_is_the_critically_damped_response(level):
    """Released from rest at z0 above the ground (and pitched by p0) with damping 1, each
    coordinate follows e(t) = (e0 + e0 w t) e^{-w t} towards the flat ground's target."""
    z0, p0 = 0.1, -0.05
    poses = predict_body_poses(FLAT, np.full(FLAT.n, level), 3.0, W, 1.0,
                               [level + z0, 0.0, p0, 0.0], 0.0, 1.0, OFFSETS)
    decay = (1 + W * OFFSETS) * np.exp(-W * OFFSETS)
    np.testing.assert_allclose(poses[:, 1], level + z0 * decay, rtol=0, atol=1e-6)
    np.testing.assert_allclose(poses[:, 2], p0 * decay, rtol=0, atol=1e-6)


def test_prediction_with_an_initial_rate_and_light_damping():
    """Underdamped (zeta = 0.3), from z(0) = 0.1, z_dot(0) = -0.4 on flat ground at 0:
    z(t) = e^{-zeta w t} (z0 cos(wd t) + (v0 + zeta w z0) / wd sin(wd t))."""
    zeta, z0, v0 = 0.3, 0.1, -0.4
    poses = predict_body_poses(FLAT, np.zeros(FLAT.n), 3.0, W, zeta, [z0, v0, 0.0, 0.0], 0.0,
                               1.0, OFFSETS)
    wd = W * math.sqrt(1 - zeta**2)
    t = OFFSETS
    expected = np.exp(-zeta * W * t) * (z0 * np.cos(wd * t)
                                        + (v0 + zeta * W * z0) / wd * np.sin(wd * t))
    np.testing.assert_allclose(poses[:, 1], expected, rtol=0, atol=1e-6)


# --- TerrainBodyMotion as a LeafSystem -----------------------------------------------------

# The ground: level at 0, a trench down to -0.2 m between x = 3.0 and 3.5 m. The body starts at
# x = 0 at 1 m/s on tracks of 3 m: its front end reaches the trench at t = 1.5 s and is in it
# from 2.0 s; its rear end (at t - 1.5) comes to the cut strip below at t = 2.6 s.
SYS_GRID = GroundGrid(-2.0, 0.02, 501)  # -2 .. 8 m
SYS_X = -2.0 + 0.02 * np.arange(501)
SYS_GROUND = np.interp(SYS_X, [3.0, 3.5], [0.0, -0.2])
# The edge's path, linear in time: above the ground from x = 0.5 to 1.0 (t = 0 .. 0.5 s),
# down to -0.1 m by x = 1.1 (t = 0.6 s), level at -0.1 m to x = 2.5 (t = 2.0 s), then back
# up to +0.05 m and on at that height.
EDGE_T = [0.0, 0.5, 0.6, 2.0, 2.1, 4.0]
EDGE_X = [0.5, 1.0, 1.1, 2.5, 2.6, 4.5]
EDGE_Z = [0.05, 0.05, -0.1, -0.1, 0.05, 0.05]
SYS_DURATION, LOG_PERIOD = 2.9, 1e-3


@pytest.fixture(scope="module")
def terrain_run():
    builder = DiagramBuilder()
    motion = builder.AddSystem(TerrainBodyMotion(SYS_GRID, SYS_GROUND, 3.0, 1.0, 0.0, W, 1.0))
    edge = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        EDGE_T, np.array([EDGE_X, EDGE_Z]))))
    builder.Connect(edge.get_output_port(), motion.GetInputPort("edge_position"))
    loggers = {name: LogVectorOutput(motion.GetOutputPort(name), builder, LOG_PERIOD)
               for name in ("pose", "velocity", "acceleration")}
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta5", accuracy=1e-10,
                                         max_step_size=LOG_PERIOD, use_error_control=True),
                         simulator)
    root = simulator.get_mutable_context()
    context = motion.GetMyMutableContextFromRoot(root)
    # At rest on the level ground at x = 0 (SYS_GROUND is 0 from -2 to 3 m).
    motion.initialize(context, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [EDGE_X[0], EDGE_Z[0]])
    initial_acceleration = motion.GetOutputPort("acceleration").Eval(context).copy()
    simulator.AdvanceTo(SYS_DURATION)
    logs = {name: logger.FindLog(root) for name, logger in loggers.items()}
    return {"time": logs["pose"].sample_times(),
            **{name: log.data().T for name, log in logs.items()},
            "ground": motion.GetOutputPort("ground").Eval(context).copy(),
            "initial_acceleration": initial_acceleration}


def test_terrain_body_starts_at_rest_on_the_ground(terrain_run):
    pose, velocity = terrain_run["pose"][0], terrain_run["velocity"][0]
    np.testing.assert_array_equal(pose, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(velocity, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(terrain_run["initial_acceleration"], [0.0, 0.0, 0.0])


def _kink_times(ground_under_rear, ground_under_front):
    """When a track end (rear at t - 1.5 m, front at t + 1.5 m) crosses a grid point where the
    piecewise-linear ground's slope changes: there the target's rate jumps."""
    times = []
    for ground, offset in ((ground_under_rear, 1.5), (ground_under_front, -1.5)):
        slope_change = np.diff(np.diff(ground))
        times.extend(SYS_X[1:-1][np.abs(slope_change) > 1e-9] + offset)
    times = np.array(times)
    return times[(times > 0) & (times < SYS_DURATION)]


def test_terrain_body_outputs_are_consistent_derivatives(terrain_run):
    """x = x0 + speed t; velocity = d/dt pose and acceleration = d/dt velocity (central
    differences of the 1 ms logs), while the body pitches into the trench and onto the cut."""
    t, pose, velocity, acceleration = (terrain_run[k] for k in ("time", "pose", "velocity",
                                                                "acceleration"))
    np.testing.assert_allclose(pose[:, 0], t, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(velocity[:, 0], 1.0)
    np.testing.assert_array_equal(acceleration[:, 0], 0.0)
    h = LOG_PERIOD
    np.testing.assert_allclose(np.diff(t), h, rtol=0, atol=1e-9)
    # The motion is not trivial: pitch down to atan(-0.2 / 3) into the trench, accelerations of
    # several m/s^2 and rad/s^2.
    assert pose[:, 2].min() < -0.06
    assert np.all(np.abs(acceleration[:, 1:]).max(axis=0) > 3.0)

    def central_difference(signal):
        return (signal[2:, 1:] - signal[:-2, 1:]) / (2 * h)

    # Velocity: a central difference errs by h^2/6 times the jerk, at most w^2 times the largest
    # jump of the target's rate (the cut ramp's slope -1.5 levelling out under the rear end:
    # 0.75 m/s in z), 4.4e-5 m/s. Measured 4.6e-5 m/s, 3.1e-5 rad/s.
    velocity_error = np.abs(central_difference(pose) - velocity[1:-1, 1:])
    assert velocity_error.max() < 1e-4
    # Acceleration: where the target's rate jumps (a kink of the ground under a track end) the
    # jerk jumps by w^2 times it, and the central difference errs by up to h/4 times that:
    # z: w^2 * 0.5 * 1.5 m/s, pitch: w^2 * 1.5 / 3 rad/s (+20 %). Measured 0.066 and 0.044.
    acceleration_error = np.abs(central_difference(velocity) - acceleration[1:-1, 1:])
    kink_bound = 1.2 * h / 4 * W**2 * 1.0 * 1.5 * np.array([0.5, 1.0 / 3.0])
    assert np.all(acceleration_error.max(axis=0) < kink_bound)
    # More than a step away from every kink, only the smooth h^2 term remains (measured 1.4e-3,
    # against accelerations of 3-5 units).
    kinks = _kink_times(terrain_run["ground"], SYS_GROUND)
    assert kinks.size >= 5
    away = np.min(np.abs(t[1:-1, None] - kinks[None, :]), axis=1) > 1.5 * h
    assert acceleration_error[away].max() < 5e-3


def test_terrain_body_pitch_settles_on_the_chord_slope(terrain_run):
    """From t = 2.0 s the front end is in the trench (-0.2 m) and until 2.53 s the rear end on
    the uncut level (0): the body settles on that chord, z = -0.1 m, pitch = atan(-0.2 / 3)."""
    t, pose = terrain_run["time"], terrain_run["pose"]
    k = np.argmin(np.abs(t - 2.5))
    assert pose[k, 1] == pytest.approx(-0.1, abs=1e-4)
    assert pose[k, 2] == pytest.approx(math.atan(-0.2 / 3.0), abs=1e-4)


def _edge_path_z(x):
    """The edge's elevation as a function of its x (its path is linear in t, x = 0.5 + t)."""
    return np.interp(x, EDGE_X, EDGE_Z)


def test_terrain_ground_changes_only_where_the_edge_passed_below(terrain_run):
    """The ground output after the run: where the edge's path went below the original ground
    (x from 1.033 to 2.567 m, the descent crossing 0 at 1.0 + 0.1 / 3, the ascent at
    2.5 + 0.2 / 3) the ground is the path; everywhere else, the original ground (before the
    cut, and after it the trench that the edge passed above)."""
    ground = terrain_run["ground"]
    below = _edge_path_z(SYS_X) < SYS_GROUND
    assert np.count_nonzero(below) == 77  # 1.04 .. 2.56 m in 2 cm steps
    np.testing.assert_array_equal(ground[~below], SYS_GROUND[~below])
    # The edge's 10 ms samples fall on grid points here, so the cut is exactly the path.
    np.testing.assert_allclose(ground[below], _edge_path_z(SYS_X[below]), rtol=0, atol=1e-9)
    level = (SYS_X > 1.11) & (SYS_X < 2.49)
    np.testing.assert_allclose(ground[level], -0.1, rtol=0, atol=1e-12)


# --- Terrain-aware preview in closed loop --------------------------------------------------

PREVIEW_DURATION_S = 4.0
"""Long enough for the front track to run down the cut trench slope (from about 2.5 s, pitching
the body to -0.052 rad by 4 s) and for eq. (17)'s preview to miss by several mrad."""
TERRAIN_PITCH_BOUND = 1e-6
"""rad (and m, for the elevation). Measured max 5.3e-10 rad (7.9e-10 m). The edge runs about
1.6 m ahead of the front track end (asserted), so the ground under the tracks' path over the
0.4 s horizon is already cut when the preview is made:
prediction and truth integrate the same filter over the same ground, and what remains is the
integrators' error (RK4 at 5 ms in the previewer, the simulator's error-controlled RK3). The
bound is a generous integration-error level, three orders above the measurement and 3-4 orders
below the paper previewer's error (6.1e-3 rad, 9.2e-3 m measured). A bound of 5x the measured
value would sit in the integrators' noise and break on any change of step sequence."""


def _horizon_end_errors(result):
    scenario, logs = result.scenario, result.logs
    horizon = scenario.nmpc.problem.prediction_horizon * scenario.nmpc.timing.sample_time_s
    t, pose, predicted = logs["time"], logs["body_pose"], logs["horizon_end_pose"]
    valid = t + horizon <= t[-1] + 1e-9
    truth = np.column_stack([np.interp(t[valid] + horizon, t, pose[:, i]) for i in range(3)])
    return t[valid], predicted[valid] - truth, pose


@pytest.fixture(scope="module")
def preview_runs():
    runs = {}
    for previewer in ("terrain", "paper"):
        scenario = copy.deepcopy(load_scenario("trench_terrain"))
        scenario.nmpc.previewer.kind = previewer
        scenario.duration_s = PREVIEW_DURATION_S
        runs[previewer] = simulate(validate_tree(scenario))
    return runs


def test_terrain_preview_predicts_the_pitch_the_body_reaches(preview_runs):
    """horizon_end_pose (the previewer's body pose for t + Np Ts) against the body pose the
    plant has at t + Np Ts: the terrain-aware preview knows the ground the tracks will run on
    and gets the pitch right while the body pitches into the trench; eq. (17)'s constant rates
    miss it by millimetres and milliradians. Measured: terrain 5.3e-10 rad, paper 6.1e-3 rad
    (at t = 2.59 s, as the front track runs down the cut slope)."""
    t, terrain_error, pose = _horizon_end_errors(preview_runs["terrain"])
    _, paper_error, _ = _horizon_end_errors(preview_runs["paper"])
    # The run does pitch the body into the trench within the compared window.
    assert pose[:, 2].min() < -0.04 and t[-1] >= PREVIEW_DURATION_S - 0.41
    # The premise of the bound: the ground the tracks reach within the horizon is already cut.
    logs = preview_runs["terrain"].logs
    lead = logs["edge_position"][:, 0] - (logs["body_pose"][:, 0] + 1.5)
    assert lead.min() > 1.0 * 0.4
    terrain_max, paper_max = np.abs(terrain_error[:, 2]).max(), np.abs(paper_error[:, 2]).max()
    assert terrain_max < TERRAIN_PITCH_BOUND
    assert paper_max > 1e-3  # eq. (17) genuinely misses here
    assert paper_max >= 5 * terrain_max
    # Elevation likewise; x at constant speed is exact for both.
    assert np.abs(terrain_error[:, 1]).max() < TERRAIN_PITCH_BOUND
    assert np.abs(paper_error[:, 1]).max() > 5 * np.abs(terrain_error[:, 1]).max()
    np.testing.assert_allclose(terrain_error[:, 0], 0.0, atol=1e-9)


# --- Scenario checks -----------------------------------------------------------------------


def test_terrain_previewer_needs_terrain():
    scenario = copy.deepcopy(load_scenario("trench_terrain"))
    scenario.nmpc.previewer.kind = "terrain"
    validate_tree(scenario)  # accepted with the terrain on
    scenario.body_motion.terrain.enabled = False
    with pytest.raises(ValueError, match=r"PreviewerSettings\.kind"):
        validate_tree(scenario)


@pytest.mark.parametrize("schema, section, field, value", [
    (UndercarriageParams, "plant:\n  undercarriage", "track_length_m", 0.2),
    (GroundProfile, "ground", "grid_step_m", 0.0),
    (UndercarriageParams, "plant:\n  undercarriage", "track_length_m", 7.0),
    (GroundProfile, "ground", "grid_step_m", 0.6),
    (UndercarriageParams, "plant:\n  undercarriage", "frequency_hz", 0.1),
    (UndercarriageParams, "plant:\n  undercarriage", "damping", 5.0)])
def test_bad_terrain_fields_are_refused_naming_the_field(schema, section, field, value):
    name = rf"{schema.__name__}\.{field}"
    with pytest.raises(ValueError, match=name):
        schema(**{field: value})
    indent = " " * (2 * (section.count("\n") + 1))
    text = f"body_motion:\n  terrain:\n    enabled: true\n{section}:\n{indent}{field}: {value}\n"
    with pytest.raises(ValueError, match=name):
        load_scenario(data=text)


def test_terrain_initial_state_rests_on_the_original_ground():
    """Ground h = 0.1 x - 0.1 (its knots at -5 and 40 m): at x0 = 2 m the tracks' chord lies on
    it, z = 0.1 m and pitch = atan(0.1), and the body drives at 0.5 m/s with no vertical or
    pitch rate. The diagram starts the plant and TerrainBodyMotion there, the plant's edge
    where the scenario's kinematics put it."""
    scenario = load_scenario(data=(
        "initial_theta1_rad: 0.05\nbody_motion:\n  x_m: [2.0]\n  speed_m_s: 0.5\n"
        "  terrain:\n    enabled: true\nground:\n  at_m: [-5.0, 40.0]\n"
        "  elevation_m: [-0.6, 3.9]\n"))
    initial = initial_conditions(scenario)
    np.testing.assert_allclose(initial.body_pose, [2.0, 0.1, math.atan(0.1)], rtol=0,
                               atol=1e-12)
    np.testing.assert_array_equal(initial.body_velocity, [0.5, 0.0, 0.0])
    assert initial.theta1_rad == 0.05
    diagram = build_diagram(scenario)
    context = diagram.CreateDefaultContext()
    set_initial_state(diagram, context, scenario)

    def output(system, port):
        system = find_system(diagram, system)
        return system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(context))

    np.testing.assert_array_equal(output("machine/body_motion", "pose"), initial.body_pose)
    np.testing.assert_array_equal(output("machine/body_motion", "velocity"),
                                  initial.body_velocity)
    np.testing.assert_allclose(output("machine/body_pose", "y0"), initial.body_pose, rtol=0,
                               atol=0)
    np.testing.assert_array_equal(output("machine/joint_state", "y0"), [0.05, 0.0])
    np.testing.assert_allclose(output("machine/edge_sensor", "edge_position"),
                               initial.edge_position, rtol=0, atol=1e-12)


def test_the_previewer_predicts_with_the_controllers_undercarriage():
    """The plant's tracks carry the body (TerrainBodyMotion reads plant.undercarriage); the
    terrain previewer predicts with the controller's own (model.undercarriage), so a model
    with other tracks is a deliberate mismatch, not ignored."""
    scenario = load_scenario("trench_terrain", overrides={
        "nmpc.previewer.kind": "terrain", "model.undercarriage.track_length_m": 2.5,
        "model.undercarriage.frequency_hz": 4.0, "model.undercarriage.damping": 0.8})
    diagram = build_diagram(scenario)
    motion, previewer = (find_system(diagram, path) for path in ("machine/body_motion",
                                                                  "controller/previewer"))
    assert (motion.track_length_m, motion.frequency_rad_s, motion.damping) == (
        3.0, 2 * math.pi * 3.0, 1.0)
    assert (previewer.track_length_m, previewer.frequency_rad_s, previewer.damping) == (
        2.5, 2 * math.pi * 4.0, 0.8)
    assert previewer.grid == motion.grid
