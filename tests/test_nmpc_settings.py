"""The NMPC's typed settings (dozer_drake.nmpc_settings): each part checks its own fields and
names them, the solver variants have only their own options, the parts reach the code that
reads them, and results and records are built by keyword."""

import dataclasses
import math

import numpy as np
import pytest

from dozer_drake.control.ocp import Ocp, PlanResult, ProgramResult
from dozer_drake.control.records import SolveRecord
from dozer_drake.model import physics
from dozer_drake.nmpc_settings import (Acados, Casadi, Ipopt, Nmpc, OcpSettings,
                                       PredictionModelSettings, PreviewerSettings, Rti, Snopt,
                                       TimingSettings)
from dozer_drake.parameters import MachineParams
from dozer_drake.systems.nmpc import NmpcController

P = MachineParams()
JOINT_RANGE = physics.joint_range(P.arm, P.cylinder)


@pytest.mark.parametrize("schema, changes, name, accepted", [
    (OcpSettings, {"prediction_horizon": 1}, "OcpSettings.prediction_horizon", "[2, 100]"),
    (OcpSettings, {"control_horizon": 11}, "OcpSettings.control_horizon", "[1, 10]"),
    (OcpSettings, {"q_growth": 0.0}, "OcpSettings.q_growth", "> 0"),
    (OcpSettings, {"joint_range_constraint": "never"}, "OcpSettings.joint_range_constraint",
     "'when_needed' or 'always'"),
    (PredictionModelSettings, {"substeps": 2}, "PredictionModelSettings.substeps", "[3, 100]"),
    (PredictionModelSettings, {"friction_smoothing_m_s": 0.001},
     "PredictionModelSettings.friction_smoothing_m_s", "[0.002, 0.1] m/s"),
    (PredictionModelSettings, {"backend": "jax"}, "PredictionModelSettings.backend",
     "'numba' or 'numpy'"),
    (TimingSettings, {"sample_time_s": 0.001}, "TimingSettings.sample_time_s",
     "[0.005, 0.5] s"),
    (TimingSettings, {"sample_time_s": 0.02, "deadline_ms": 25.0},
     "TimingSettings.deadline_ms", "(0, 20] ms"),
    (TimingSettings, {"command_release_period_ms": 30.0},
     "TimingSettings.command_release_period_ms", "[0.1, 20] ms"),
    (Snopt, {"max_iterations": 0}, "Snopt.max_iterations", "an integer >= 1"),
    (Snopt, {"preconditioner_refresh_iterations": -1},
     "Snopt.preconditioner_refresh_iterations", ">= 0"),
    (Ipopt, {"optimality_tolerance": 0.0}, "Ipopt.optimality_tolerance", "> 0"),
    (Ipopt, {"warm_start_gauss_newton_steps": 21}, "Ipopt.warm_start_gauss_newton_steps",
     "[0, 20]"),
    (Rti, {"iterations": 0}, "Rti.iterations", "[1, 10]"),
    (Rti, {"step_tolerance": 0.0}, "Rti.step_tolerance", "> 0"),
    (Rti, {"qp_solver": "gurobi"}, "Rti.qp_solver", "'osqp' or 'clarabel'"),
    (Casadi, {"method": "sqp"}, "Casadi.method", "'ipopt', 'ipopt-mx', 'sqp-gn' or "
                                                "'sqp-gn-jit'"),
    (Acados, {"nlp_solver": "ddp"}, "Acados.nlp_solver", "'rti' or 'sqp'"),
    (Acados, {"max_iterations": 1.5}, "Acados.max_iterations", "an integer >= 1"),
    (PreviewerSettings, {"kind": "lidar"}, "PreviewerSettings.kind", "'paper' or 'terrain'"),
    (PreviewerSettings, {"ik_iterations": 11}, "PreviewerSettings.ik_iterations", "[0, 10]"),
])
def test_each_part_names_its_bad_field_and_the_accepted_range(schema, changes, name, accepted):
    with pytest.raises(ValueError) as error:
        schema(**changes)
    message = str(error.value)
    assert message.startswith(f"{name} = ") and accepted in message and "\n" not in message


def test_the_variants_hold_only_their_own_options():
    fields = {cls: {f.name for f in dataclasses.fields(cls)}
              for cls in (Snopt, Ipopt, Rti, Casadi, Acados)}
    common = {"max_iterations", "optimality_tolerance", "warm_start_gauss_newton_steps"}
    assert fields[Snopt] == common | {"preconditioner_refresh_iterations"}
    assert fields[Ipopt] == common
    assert fields[Rti] == {"iterations", "preparation", "line_search", "step_tolerance",
                           "qp_solver"}
    assert fields[Casadi] == common | {"method"}
    assert fields[Acados] == common | {"nlp_solver", "preparation"}


def test_deadline_is_half_the_sample_time_by_default():
    assert TimingSettings(sample_time_s=0.02).deadline_s == pytest.approx(0.01)
    assert TimingSettings(deadline_ms=7.0).deadline_s == pytest.approx(7e-3)
    assert TimingSettings(deadline_ms=math.inf).deadline_s == math.inf


def test_the_controller_hands_each_part_to_the_code_that_reads_it():
    """The OCP from nmpc.problem (eq. 15's weights), the prediction model from nmpc.model and
    timing's sample time, the backend from nmpc.solver, the periodic update at timing's Ts."""
    nmpc = Nmpc(problem=OcpSettings(prediction_horizon=8, control_horizon=3, q_weight=3.0,
                                    q_growth=1.5, w_weight=11.0, cost_scale=2.0),
                model=PredictionModelSettings(substeps=9, backend="numpy"),
                timing=TimingSettings(sample_time_s=0.05, deadline_ms=math.inf),
                solver=Rti(iterations=2))
    controller = NmpcController(P, nmpc, JOINT_RANGE)
    weights = 3.0 * 1.5 ** np.arange(8.0)
    weights[-1] = 11.0
    np.testing.assert_allclose(controller.ocp.error_weights, 2.0 * weights, rtol=1e-15)
    assert (controller.ocp.prediction_horizon, controller.ocp.control_horizon) == (8, 3)
    assert controller.model.sample_time_s == 0.05 and controller.model.substeps == 9
    assert controller.model.backend == "numpy"
    assert controller.solver_options()["rti_iterations"] == 2
    assert controller.GetInputPort("reference").size() == 8
    assert controller.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == 0.05
    assert Ocp.from_settings(nmpc.problem, JOINT_RANGE).input_weight == pytest.approx(
        2.0 * nmpc.problem.r_weight)


def test_results_and_records_are_built_by_keyword_only():
    """No positional booleans: a result or record with positional fields is refused."""
    with pytest.raises(TypeError):
        ProgramResult(np.zeros(2), False, "kIterationLimit", math.nan, False)
    with pytest.raises(TypeError):
        PlanResult(np.zeros(2), True, "x", 0.0, False, False, 1, 0.1, False)
    with pytest.raises(TypeError):
        SolveRecord(0.0, 1.0, True, "kSolutionFound", 1, 0.0, 0.0, False)
    record = SolveRecord(time_s=0.0, wall_ms=1.0, success=True, status="kSolutionFound",
                         cost_evaluations=3, cost=2.0, command=0.5, fallback=False,
                         inexact=True)
    assert SolveRecord.from_vector(record.to_vector()) == record
