"""The figures of an NMPC run (plotting.py): which are written, and that what they draw is the
run's data (the Figure's line data, not pixels)."""

import copy
import csv
import dataclasses
import math

import numpy as np
import pytest

from dozer_drake.analysis import plotting
from dozer_drake.analysis.outputs import run_to_folder
from dozer_drake.loading import load_scenario


@pytest.fixture(scope="module")
def trench(tmp_path_factory):
    """A short trench run: the body drives, the reference is in the space domain."""
    scenario = load_scenario("trench", overrides={"duration_s": 1.5, "reference.at": [3.5, 4.5]})
    return run_to_folder(scenario, tmp_path_factory.mktemp("trench"))


@pytest.fixture(scope="module")
def stationary(tmp_path_factory):
    """A short stationary run: the body stands still, the reference is in the time domain."""
    scenario = load_scenario("stationary", overrides={"duration_s": 1.0})
    return run_to_folder(scenario, tmp_path_factory.mktemp("stationary"))


def _lines(fig, label_start: str) -> list:
    return [line for ax in fig.axes for line in ax.get_lines()
            if str(line.get_label()).startswith(label_start)]


def test_figures_written_for_each_kind_of_run(trench, stationary):
    always = {"fig_world_elevation.png", "fig_joint_angle.png", "fig_valve_pressures.png",
              "fig_solve_times.png"}
    for run, extra in ((trench, {"fig_body_motion.png", "fig_cut_profile.png"}),
                       (stationary, set())):
        written = {path.name for path in run.files if path.suffix == ".png"}
        assert written == always | extra
        assert {p.name for p in run.out_dir.glob("*.png")} == always | extra


def test_solve_time_figure_shows_solves_csv_against_the_sample_time(trench):
    with open(trench.out_dir / "solves.csv") as stream:
        rows = list(csv.DictReader(stream))
    fig = plotting.solve_times_figure(trench.result)
    (solves,) = _lines(fig, "solve wall time")
    np.testing.assert_array_equal(solves.get_xdata(), [float(r["time_s"]) for r in rows])
    np.testing.assert_array_equal(solves.get_ydata(), [float(r["wall_ms"]) for r in rows])
    (sample_time,) = _lines(fig, "sample time Ts")
    np.testing.assert_allclose(sample_time.get_ydata(), [40.0, 40.0])
    # The trench sets no deadline: the default, half the 40 ms sample time.
    assert trench.result.scenario.nmpc.timing.deadline_ms == 0.0
    (deadline,) = _lines(fig, "deadline 20 ms")
    np.testing.assert_allclose(deadline.get_ydata(), [20.0, 20.0])


@pytest.mark.parametrize("deadline_ms, drawn", [(25.0, [25.0, 25.0]), (math.inf, None)])
def test_solve_time_figure_draws_the_deadline_the_scenario_sets(trench, deadline_ms, drawn):
    """A deadline set in the scenario is drawn where it is; none (inf) draws no line."""
    scenario = copy.copy(trench.result.scenario)
    nmpc = scenario.nmpc
    scenario.nmpc = dataclasses.replace(nmpc, timing=dataclasses.replace(nmpc.timing,
                                                                         deadline_ms=deadline_ms))
    fig = plotting.solve_times_figure(dataclasses.replace(trench.result, scenario=scenario))
    lines = _lines(fig, "deadline")
    if drawn is None:
        assert lines == []
    else:
        (deadline,) = lines
        np.testing.assert_allclose(deadline.get_ydata(), drawn)


@pytest.mark.parametrize("run_name, bound_mm", [("stationary", 4.0), ("trench", 7.0)])
def test_world_error_panel_has_the_papers_bound(request, run_name, bound_mm):
    result = request.getfixturevalue(run_name).result
    fig = plotting.world_elevation_figure(result)
    error_axis = fig.axes[1]
    dashed = [line for line in error_axis.get_lines()
              if line.get_linestyle() != "-" and np.ptp(line.get_ydata()) == 0
              and np.isclose(abs(line.get_ydata()[0]), bound_mm)]
    assert sorted(line.get_ydata()[0] for line in dashed) == [-bound_mm, bound_mm]
    assert any(f"±{bound_mm:g} mm" in text.get_text()
               for text in error_axis.get_legend().get_texts())


def test_cut_profile_figure_draws_the_cut_along_world_x(trench):
    result = trench.result
    fig = plotting.cut_profile_figure(result)
    (cut,) = _lines(fig, "ground as cut")
    (edge,) = _lines(fig, "blade edge")
    (desired,) = _lines(fig, "desired profile")
    (original,) = _lines(fig, "original ground")
    x, z = cut.get_xdata(), cut.get_ydata()
    logs = result.logs["edge_position"]
    np.testing.assert_array_equal(edge.get_xdata(), logs[:, 0])
    np.testing.assert_array_equal(edge.get_ydata(), logs[:, 1])
    np.testing.assert_allclose(original.get_ydata(), 0.0)  # trench: no soil, no terrain
    np.testing.assert_allclose(desired.get_ydata(), np.interp(
        desired.get_xdata(), [3.5, 4.5], [0.0, -0.2]), atol=0.03)  # a smooth step
    # Where the edge passed the ground is cut to its path. The edge moves 1 cm per logged sample
    # at 1 m/s, half a 2 cm grid step, so a move that sweeps no grid point cuts the nearest one
    # (up to 1 cm away) to the sample's elevation: off by at most 1 cm times the path's slope.
    # Ahead of the edge the ground is as it was.
    slope = np.max(np.abs(np.diff(logs[:, 1]) / np.diff(logs[:, 0])))
    passed = (x > logs[0, 0]) & (x < logs[-1, 0])
    np.testing.assert_allclose(z[passed], np.minimum(0.0, np.interp(x[passed], *logs.T)),
                               atol=0.01 * slope + 1e-9)
    np.testing.assert_array_equal(z[x > logs[-1, 0] + 0.02], 0.0)
    assert z.min() < -0.15
