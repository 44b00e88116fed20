"""`python -m dozer_drake.apps.bench` on a short scenario: the JSON rows it writes, their statistics
against the runs they summarise, the same-run ratio to the CasADi peer, and the solver floor."""

import io
import json

import numpy as np
import pytest

from dozer_drake.apps.bench import configurations, main, profiling, scaling, statistics, tables

pytest.importorskip("casadi")

SHORT = """
name: short_bench
duration_s: 0.6
controller: nmpc
start_on_reference: true
reference:
  domain: time
  at: [0.0, 0.1, 0.6]
  elevation_m: [0.03, 0.03, 0.0]
nmpc:
  timing:
    deadline_ms: .inf  # the solvers' results compared, not the machine's load
"""

REQUIRED = ("scenario", "config", "solve_ms_median", "solve_ms_p99", "solve_ms_max",
            "world_error_max_m", "world_error_rms_m", "failures", "realtime_factor",
            "deadline_misses")


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bench")
    scenario_file = folder / "short_bench.yaml"
    scenario_file.write_text(SHORT)
    json_file = folder / "rows.json"
    status = main.main(["--scenarios", str(scenario_file), "--configs", "drake-snopt",
                         "casadi-ipopt", "--repeats", "2", "--json", str(json_file)])
    if status != 0:  # not an AssertionError: the xfail below must not take it for its limit
        raise RuntimeError(f"bench's main returned {status}")
    return json.loads(json_file.read_text())


def test_rows_have_the_issue_keys_and_summarise_their_runs(rows):
    assert [r["config"] for r in rows] == ["drake-snopt", "casadi-ipopt"]
    for row in rows:
        assert all(row[key] is not None for key in REQUIRED)
        assert row["scenario"] == "short_bench" and row["repeats"] == 2
        assert row["solves"] == 15  # t = 0, 0.04, ..., 0.56
        for key in ("solve_ms_median", "solve_ms_max", "world_error_max_m", "realtime_factor"):
            assert row[key] == pytest.approx(np.median([run[key] for run in row["per_run"]]))
        assert row["solve_ms_median"] <= row["solve_ms_p99"] <= row["solve_ms_max"]
        assert row["failures"] == 0
        assert row["deadline_misses"] == 0
        assert row["tracks_as_well"] is True
        assert row["world_error_rms_m"] <= row["world_error_max_m"] < 2e-3


def test_peer_solves_the_same_problem_and_its_ratio_is_measured_in_the_same_run(rows):
    ours, peer = rows
    # The same OCP (tests/test_casadi_peer.py checks the costs at random plans); the two closed
    # loops agree too (the last test). The edge's
    # difference is against the same repeat's drake-snopt run: with a time-domain reference
    # both errors are z(t) - z_ref(t) at the same t, so max |dz| >= | max |e| - max |e_snopt| |.
    for peer_run, our_run in zip(peer["per_run"], ours["per_run"], strict=True):
        assert peer_run["edge_dz_vs_snopt_max_m"] >= abs(
            peer_run["world_error_max_m"] - our_run["world_error_max_m"]) - 1e-12  # rounding
    assert peer["solve_ms_median_ratio"] == pytest.approx(
        peer["solve_ms_median"] / ours["solve_ms_median"])
    assert peer["solve_ms_p99_ratio"] == pytest.approx(
        peer["solve_ms_p99"] / ours["solve_ms_p99"])
    paired = [p["solve_ms_median"] / o["solve_ms_median"]
              for p, o in zip(peer["per_run"], ours["per_run"], strict=True)]
    np.testing.assert_allclose(peer["solve_ms_median_ratio_per_repeat"], paired)
    assert 0.0 <= ours["model_time_share"] <= 1.0 and peer["model_time_share"] < 0.1
    # One rollout's time, from each solve's model_ms / rollouts: below its whole solve's.
    assert 0.0 < 1e-3 * ours["rollout_us_median"] < ours["solve_ms_median"]
    assert peer["rollout_us_median"] is None


def test_solver_floor_counts_snopts_evaluations():
    """On its quadratic SNOPT needs a handful of evaluations, each costing at least the
    10 us callback."""
    floor = profiling.solver_floor(solves=20)
    assert 2 <= floor["evaluations_mean"] <= 30
    assert floor["ms_per_evaluation"] > 0.005


def _row(config, median, p99, error_max, scenario="s"):
    run = {"solve_ms_median": median, "solve_ms_p99": p99}
    return {"scenario": scenario, "config": config, "solve_ms_median": median,
            "solve_ms_p99": p99, "world_error_max_m": error_max, "per_run": [run]}


def test_table_shows_the_solvers_own_time_per_phase_where_reported():
    """`own ms` / `own prp`: acados's own time of its feedback and preparation phases beside
    the row's wall time; '-' for a solver that reports none."""
    rows = [_row("drake-rti", 0.4, 0.8, 1.0e-3), _row("acados-rti", 0.54, 1.0, 1.2e-3)]
    for row in rows:
        row.update({key: 0 for key in ("solves", "deadline_misses", "failures", "inexact")})
        row.update({key: 0.0 for key in ("solve_ms_p95", "solve_ms_max", "iterations_mean",
                                         "model_time_share", "setup_s", "wall_s",
                                         "realtime_factor", "world_error_rms_m")})
        row.update(rollout_us_median=None, edge_dz_vs_snopt_max_m=None)
    rows[1].update(solver_ms_median=0.19, preparation_solver_ms_median=0.32,
                   preparation_ms_median=0.61)
    header, _, ours, peer = tables.format_table(rows).splitlines()
    own, own_prep = header.index(" own ms") + len(" own ms"), header.index("own prp") + 7
    assert peer[:own].endswith("0.19") and peer[:own_prep].endswith("0.32")
    assert ours[:own].endswith("-") and ours[:own_prep].endswith("-")


def test_ratios_count_against_the_fastest_peer_that_tracks_as_well():
    """A faster peer that tracks worse than drake-snopt + 0.3 mm is named, not compared."""
    rows = [_row("drake-snopt", 2.0, 10.0, 1.0e-3), _row("acados-rti", 0.5, 1.0, 2.0e-3),
            _row("casadi-sqp-gn-jit", 8.0, 40.0, 1.1e-3),
            _row("casadi-ipopt", 30.0, 90.0, 1.0e-3), _row("acados-sqp", 4.0, 20.0, 1.2e-3)]
    lines = tables.ratio_lines(rows)
    assert [r["tracks_as_well"] for r in rows] == [True, False, True, True, True]
    assert lines[0] == ("s: fastest peer that tracks as well: acados-sqp / drake-snopt = 2.0 "
                        "(median), 2.0 (p99)")
    assert lines[1] == ("s: fastest CasADi that tracks as well: casadi-sqp-gn-jit / "
                        "drake-snopt = 4.0 (median), 4.0 (p99)")
    assert "acados-rti" in lines[2] and "not tracking as well" in lines[2]
    assert lines[3] == "s: like for like: acados-sqp / drake-snopt = 2.0 (median), 2.0 (p99)"
    assert rows[2]["solve_ms_p99_ratio"] == pytest.approx(4.0)


def test_ratios_also_count_against_the_fastest_of_ours_that_tracks_as_well():
    """drake-sqp-gn, faster than drake-snopt and tracking as well, is what the peers are
    compared with too; drake-rti, faster still but tracking worse, is not."""
    rows = [_row("drake-snopt", 2.0, 10.0, 1.0e-3), _row("drake-sqp-gn", 1.0, 2.0, 1.1e-3),
            _row("drake-rti", 0.25, 0.5, 2.0e-3), _row("casadi-sqp-gn-jit", 6.0, 40.0, 1.1e-3),
            _row("acados-sqp", 3.0, 20.0, 1.2e-3)]
    lines = tables.ratio_lines(rows)
    assert ("s: fastest peer against the fastest of ours, both tracking as well: acados-sqp / "
            "drake-sqp-gn = 3.0 (median), 10.0 (p99)") in lines
    assert ("s: fastest CasADi against the fastest of ours, both tracking as well: "
            "casadi-sqp-gn-jit / drake-sqp-gn = 6.0 (median), 20.0 (p99)") in lines
    assert "s: like for like: acados-sqp / drake-sqp-gn = 3.0 (median), 10.0 (p99)" in lines


def test_scaling_fields_keep_the_weight_spread():
    base = configurations.configured_scenario("trench", "drake-snopt").nmpc
    problem = base.problem
    for horizon in (10, 20, 40):
        fields = scaling.scaling_fields(horizon, 12, base)
        assert fields["problem.control_horizon"] == horizon // 2
        assert fields["model.substeps"] == 12
        spread = fields["problem.q_growth"] ** (horizon - 2)
        assert spread == pytest.approx(problem.q_growth ** (problem.prediction_horizon - 2))
    assert scaling.scaling_fields(10, 6, base)["problem.q_growth"] == pytest.approx(
        problem.q_growth)
    # The fields apply where they say (paths below nmpc).
    scaled = configurations.configured_scenario("trench", "drake-snopt",
                                       scaling.scaling_fields(20, 12, base)).nmpc
    assert (scaled.problem.prediction_horizon, scaled.problem.control_horizon,
            scaled.model.substeps) == (20, 10, 12)


def test_configurations_without_their_extra_are_skipped_by_name(monkeypatch):
    monkeypatch.setattr(configurations, "missing_extra",
                        lambda c: "acados" if c.startswith("acados") else None)
    stream = io.StringIO()
    kept = configurations.runnable(["drake-snopt", "acados-rti", "acados-sqp", "casadi-sqp-gn"],
                          stream)
    assert kept == ["drake-snopt", "casadi-sqp-gn"]
    assert stream.getvalue() == ("bench: the acados extra is not installed (pip install "
                                 "'dozer_drake[acados]'): skipping acados-rti, acados-sqp\n")


def test_edge_difference_is_against_the_snopt_run_of_the_same_repeat(monkeypatch):
    """`edge_dz_vs_snopt_max_m` of every run: max |z - z_snopt| against drake-snopt's run of the
    same repeat (drake-snopt runs first whatever the order asked for), 0 for drake-snopt's own;
    the row's value is the median over the repeats. Edge logs made up here, one per run."""
    edges = {("drake-snopt", 0): [0.0, 1.0, 2.0], ("casadi-ipopt", 0): [0.0, 1.5, 2.0],
             ("drake-snopt", 1): [0.0, 2.0, 4.0], ("casadi-ipopt", 1): [0.25, 2.0, 4.0]}
    calls = []

    def run_once(name, config):
        repeat = sum(c == config for c in calls)
        calls.append(config)
        stats = {key: 1.0 for key in statistics.STAT_KEYS} | {"edge_dz_vs_snopt_max_m": None}
        return stats, np.array(edges[config, repeat])

    monkeypatch.setattr(statistics, "run_once", run_once)
    rows = statistics.benchmark(["s"], ["casadi-ipopt", "drake-snopt"], repeats=2,
                           stream=io.StringIO())
    assert calls == ["drake-snopt", "casadi-ipopt"] * 2
    peer, ours = rows  # in the order asked for
    assert [r["edge_dz_vs_snopt_max_m"] for r in peer["per_run"]] == [0.5, 0.25]
    assert [r["edge_dz_vs_snopt_max_m"] for r in ours["per_run"]] == [0.0, 0.0]
    assert peer["edge_dz_vs_snopt_max_m"] == pytest.approx(0.375)


def test_snopt_and_the_ipopt_peer_close_the_same_loop(rows):
    """Issue 12's limit, lifted by the exponential step of the limit valves (issue 19): with
    RK4 at Ts / 6 the open make-up valve (up to 8000 1/s) left SNOPT and IPOPT at points a few
    percent apart in cost on two solves while lowering fast, and the loops parted by 0.8 mm."""
    # Its set-up, the rows and their edge difference, is checked by the tests above.
    peer = rows[1]
    assert peer["edge_dz_vs_snopt_max_m"] < 1e-6


def test_the_estimator_rows_time_the_ekf_against_the_nmpc_sample(rows):
    """The EKF's update time, per suite (apps.bench.estimator): 4 updates of the 10 ms sensor
    sample per 40 ms NMPC sample (the sensing study's deadline is off, so the budget is the
    sample time), and the share is those 4 at the CPU p99 over 40 ms."""
    from dozer_drake.apps.bench.estimator import SUITES

    estimator = rows[0]["estimator_update"]
    assert [r["suite"] for r in estimator] == list(SUITES)
    for r in estimator:
        assert r["updates_per_nmpc_sample"] == 4 and r["budget_ms"] == 40.0
        assert 0 < r["cpu_us_median"] <= r["cpu_us_p99"]
        assert r["budget_share_p99"] == pytest.approx(4 * r["cpu_us_p99"] * 1e-3 / 40.0)
