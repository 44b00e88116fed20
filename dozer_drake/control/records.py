"""What each NMPC solve did, as a record of fixed numeric fields.

A record is a vector (`SolveRecord.to_vector`) so that the controller keeps the latest one in
its discrete state and the diagram logs it like any other signal: the log of a run lives in
that run's Context, never on the system (two simulations of one diagram cannot mix their
records). `SolveLog` reads such a log back into records and columns.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

NON_FINITE_MEASUREMENT = "non-finite measurement"
EXCEPTION = "exception"
OTHER_STATUS = "other"
DEADLINE = "deadline"
"""The solve was stopped at nmpc.timing.deadline_ms (the best feasible plan, or the shifted one)."""
FORCED_FAILURE = "forced failure"
"""The solve failed by a fault the scenario injected (`fault_settings.SolverFailure`)."""
QP_FAILED = "qp failed"
"""The real-time iteration's QP was not solved (rti backend)."""

STATUS_NAMES = (
    NON_FINITE_MEASUREMENT, EXCEPTION,
    # Drake's SolutionResult (SNOPT and IPOPT through MathematicalProgram).
    "kSolutionFound", "kInvalidInput", "kInfeasibleConstraints", "kUnbounded",
    "kSolverSpecificError", "kInfeasibleOrUnbounded", "kIterationLimit", "kDualInfeasible",
    "kSolutionResultNotSet",
    # IPOPT's return statuses (the CasADi peer).
    "Solve_Succeeded", "Solved_To_Acceptable_Level", "Infeasible_Problem_Detected",
    "Search_Direction_Becomes_Too_Small", "Diverging_Iterates", "User_Requested_Stop",
    "Feasible_Point_Found", "Maximum_Iterations_Exceeded", "Restoration_Failed",
    "Error_In_Step_Computation", "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded",
    "Not_Enough_Degrees_Of_Freedom", "Invalid_Problem_Definition", "Invalid_Option",
    "Invalid_Number_Detected", "Unrecoverable_Exception", "NonIpopt_Exception_Thrown",
    "Insufficient_Memory", "Internal_Error",
    OTHER_STATUS,
    # Added later, after OTHER_STATUS, so that the codes of older logs keep their meaning.
    DEADLINE, QP_FAILED,
    # acados's return statuses (control.acados_backend.ACADOS_STATUS).
    "ACADOS_SUCCESS", "ACADOS_NAN_DETECTED", "ACADOS_MAXITER", "ACADOS_MINSTEP",
    "ACADOS_QP_FAILURE", "ACADOS_READY",
    FORCED_FAILURE,
)
"""Solver statuses by code: a record stores the index (an unknown status is OTHER_STATUS)."""


def status_code(status: str) -> int:
    return STATUS_NAMES.index(status if status in STATUS_NAMES else OTHER_STATUS)


@dataclass(kw_only=True)
class SolveRecord:
    """What one NMPC solve did (constructed by keyword: a record has many booleans)."""

    time_s: float
    wall_ms: float
    success: bool
    status: str
    cost_evaluations: int
    """The solver's effort: prediction-model rollouts for the Drake solvers (every rollout of
    the solve, warm start and checks included), IPOPT iterations for the CasADi peer."""
    cost: float
    command: float
    fallback: bool
    """The solve's result was not used: the shifted previous plan was applied."""
    inexact: bool = False
    """The solver stopped at its iteration limit with a finite plan better than the warm start,
    and that plan was applied (real-time practice: a better plan now beats none)."""
    model_ms: float = 0.0
    """Wall time of this solve spent in the prediction model's rollouts (values and
    sensitivities): the rest is the solver and its callbacks. For the CasADi peer, whose model
    runs inside IPOPT, only the rollouts of our warm start and plan checks."""
    joint_constrained: bool = False
    """The program with the joint-range constraint was solved (see
    nmpc.problem.joint_range_constraint): always, or because the plan of the program without it left the joint range."""
    # Fields added later go at the end: a record's vector (and a CSV of records) keeps the
    # older fields' positions.
    deadline_stop: bool = False
    """The solve was stopped at nmpc.timing.deadline_ms and applied its best feasible plan so
    far (if better than the shifted plan; else the shifted plan, a fallback)."""
    delay_ms: float = 0.0
    """Computation delay applied in the simulation: the command of this solve acts this long
    after time_s (nmpc.timing.command_timing: 0 for "start", Ts for "next_sample", the measured wall
    time rounded up to the release grid for "measured")."""
    preparation_ms: float = 0.0
    """Wall time of the preparation phase that followed this solve's command (the real-time
    iteration with Rti.preparation; 0 otherwise): computed after the command is out, so
    it delays no command, but it must fit in the sample."""
    prepared: bool = False
    """This solve's feedback phase used a linearisation prepared before its measurement (the
    real-time iteration): no rollout before the command."""
    preparation_rollouts: int = 0
    """Prediction-model rollouts of the preparation phase after this solve (0 without one)."""
    solver_ms: float = 0.0
    """The solver's own time for this solve's programs as it reports it (acados's
    get_stats("time_tot"): its feedback phase when prepared), within wall_ms; 0 where the
    solver reports none. wall_ms - solver_ms is the interface around it."""
    preparation_solver_ms: float = 0.0
    """The same for the preparation phase after this solve (acados's own preparation phase);
    0 where there is none or the solver reports none."""

    def to_vector(self) -> np.ndarray:
        return np.array([float(status_code(value)) if f.name == "status" else float(value)
                         for f, value in zip(FIELDS, dataclasses.astuple(self), strict=True)])

    @classmethod
    def from_vector(cls, vector) -> SolveRecord:
        values = {}
        for f, value in zip(FIELDS, np.asarray(vector, dtype=float), strict=True):
            if f.name == "status":
                values[f.name] = STATUS_NAMES[int(value)]
            elif f.type in ("bool", bool):
                values[f.name] = bool(value)
            elif f.type in ("int", int):
                values[f.name] = int(value)
            else:
                values[f.name] = float(value)
        return cls(**values)


FIELDS = dataclasses.fields(SolveRecord)
FIELD_NAMES = tuple(f.name for f in FIELDS)
RECORD_SIZE = len(FIELDS)


def no_solve_yet() -> np.ndarray:
    """The record vector before the first solve: time NaN marks it as no solve."""
    vector = np.zeros(RECORD_SIZE)
    vector[FIELD_NAMES.index("time_s")] = math.nan
    return vector


class SolveLog:
    """The records of a run, from the logged record vectors (samples x RECORD_SIZE); samples
    holding no solve (`no_solve_yet`) and repeats of a record are dropped."""

    def __init__(self, vectors=None):
        data = np.zeros((0, RECORD_SIZE)) if vectors is None else np.asarray(vectors, float)
        data = data.reshape(-1, RECORD_SIZE)
        times = data[:, FIELD_NAMES.index("time_s")]
        keep = np.isfinite(times)
        # A logger sampling faster than Ts sees one record several times.
        keep[1:] &= times[1:] != times[:-1]
        self._data = data[keep]
        self.records = [SolveRecord.from_vector(row) for row in self._data]

    @classmethod
    def from_vector_log(cls, log, latest=None) -> SolveLog:
        """From a VectorLog of the controller's `solve_record` port, sampled at Ts. A sample at
        t_k holds the solve of t_{k-1}, so the latest solve is not in the log yet: pass the
        port's current value as `latest` to include it."""
        data = log.data().T
        if latest is not None:
            data = np.vstack([data, np.asarray(latest, dtype=float)])
        return cls(data)

    def __len__(self) -> int:
        return len(self.records)

    def vectors(self) -> np.ndarray:
        """The records as vectors (records x RECORD_SIZE): `SolveLog(vectors)` rebuilds it."""
        return self._data.copy()

    @property
    def failures(self) -> int:
        return int(np.sum(self.array("fallback")))

    @property
    def deadline_fallbacks(self) -> int:
        """Failures that were deadline stops with no better plan than the shifted one: the
        machine's load, not the solver (failures - deadline_fallbacks are the solver's)."""
        return int(np.sum(self.array("fallback") * self.array("deadline_stop")))

    @property
    def inexact(self) -> int:
        return int(np.sum(self.array("inexact")))

    def array(self, name: str) -> np.ndarray:
        if name == "status":
            raise ValueError("SolveLog.array('status'): statuses are names; use records")
        return self._data[:, FIELD_NAMES.index(name)].copy()

    def statuses(self) -> dict[str, int]:
        """How many solves ended with each status."""
        counts: dict[str, int] = {}
        for record in self.records:
            counts[record.status] = counts.get(record.status, 0) + 1
        return dict(sorted(counts.items()))
