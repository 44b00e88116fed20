"""Per-run data lives in the Context: one diagram simulated with two Contexts, advanced in turns,
gives each run the logs (signals and NMPC solve records) it gives when run alone.

The systems with state of their own are all in the diagram: the NMPC (plan, command, solve
record), the load observer, the terrain-coupled body motion (the cut ground) and the plant.
"""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from dozer_drake.build.diagram import (
    SOLVE_LOG,
    build_diagram,
    find_system,
    logged_outputs,
    set_initial_state,
)
from dozer_drake.control.records import FIELD_NAMES, SolveLog
from dozer_drake.loading import load_scenario

DURATION_S = 0.6
CHUNK_S = 0.05
"""Both kinds of run advance in the same steps, so that their integrators step alike; 0.05 s
is not a multiple of Ts, so the turns change hands between two NMPC samples too."""
TIMED = ("wall_ms", "model_ms", "preparation_ms")
"""Record fields that measure this machine's wall time, not the run."""


SOLVERS = ("snopt", "rti")
"""The real-time iteration keeps its prepared linearisation in the Context too."""


def _scenarios(solver):
    # No deadline: runs compared bit for bit must not depend on how fast the machine is.
    base = load_scenario("trench_terrain", solver=solver, overrides={
        "duration_s": DURATION_S, "estimator.enabled": True, "nmpc.timing.deadline_ms": ".inf"})
    # The second run starts from other chamber pressures: another trajectory, same diagram.
    return base, dataclasses.replace(base, initial_pressure_a_pa=2.5e6)


def _simulator(diagram, scenario):
    simulator = Simulator(diagram)
    ApplySimulatorConfig(scenario.simulator, simulator)
    set_initial_state(diagram, simulator.get_mutable_context(), scenario)
    simulator.Initialize()
    return simulator


def _logs(diagram, scenario, context):
    logs = {name: find_system(diagram, f"log_{name}").FindLog(context).data().copy()
            for name in logged_outputs(scenario)}
    records = SolveLog.from_vector_log(find_system(diagram, SOLVE_LOG).FindLog(context))
    untimed = [i for i, name in enumerate(FIELD_NAMES) if name not in TIMED]
    logs["solve_records"] = records._data[:, untimed]
    return logs


def _chunks():
    return np.arange(CHUNK_S, DURATION_S + 1e-9, CHUNK_S)


@pytest.fixture(scope="module", params=SOLVERS)
def separate_runs(request):
    """Each scenario on a diagram of its own: (solver, logs of each)."""
    runs = []
    for scenario in _scenarios(request.param):
        diagram = build_diagram(scenario)
        simulator = _simulator(diagram, scenario)
        for t in _chunks():
            simulator.AdvanceTo(t)
        runs.append(_logs(diagram, scenario, simulator.get_context()))
    return request.param, runs


def test_one_diagram_two_interleaved_contexts_log_as_separate_runs(separate_runs):
    solver, separate_runs = separate_runs
    scenarios = _scenarios(solver)
    diagram = build_diagram(scenarios[0])
    simulators = [_simulator(diagram, scenario) for scenario in scenarios]
    for t in _chunks():
        for simulator in simulators:
            simulator.AdvanceTo(t)
    for scenario, simulator, alone in zip(scenarios, simulators, separate_runs, strict=True):
        together = _logs(diagram, scenario, simulator.get_context())
        assert together.keys() == alone.keys()
        for name in alone:
            np.testing.assert_array_equal(together[name], alone[name], err_msg=name)
    # The two runs did differ (else the test could not tell them apart), and solved every Ts.
    first, second = separate_runs
    assert np.max(np.abs(first["pressures"] - second["pressures"])) > 1e5
    assert len(first["solve_records"]) == round(DURATION_S / 0.04)


def test_a_reused_diagram_starts_clean(separate_runs):
    """A worker reusing a diagram: the second of two runs on it, from a new Simulator (a new
    Context), repeats the run on a fresh diagram exactly: nothing of the first run survives
    on the systems."""
    solver, separate_runs = separate_runs
    scenario = _scenarios(solver)[0]
    diagram = build_diagram(scenario)
    for _ in range(2):
        simulator = _simulator(diagram, scenario)
        for t in _chunks():
            simulator.AdvanceTo(t)
        logs = _logs(diagram, scenario, simulator.get_context())
        for name, expected in separate_runs[0].items():
            np.testing.assert_array_equal(logs[name], expected, err_msg=name)
