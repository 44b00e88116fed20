"""The OCP through Drake's MathematicalProgram, solved by SNOPT or IPOPT.

Preconditioning: the solver's decision variables are z with u = u_s + T z, where u_s is the
program's start and T = L^-T for the Cholesky factor L of the Gauss-Newton Hessian
(`ShootingProblem.gauss_newton_hessian`) at u_s. The cost in z then has a Hessian near the
identity, which the solvers' quasi-Newton updates start from; the box on u becomes a linear
constraint on z. This changes how the solver walks, not what it solves.

Both programs (with and without the joint-range constraint) are built once. Their Python
callbacks read the problem being solved from `_active`, which is set for the duration of one
`solve_program` call only: no data of one solve survives into the next.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

from dozer_drake.control.ocp import (DEADLINE_RESERVE_S, INPUT_BOUNDS, Ocp, ProgramResult,
                                     ShootingProblem)
from dozer_drake.nmpc_settings import Ipopt, Snopt, TimingSettings

IPOPT_DEADLINE_RESERVE_S = 1.0e-3
"""IPOPT's wind-down from a raised `DeadlineReached` to solve_ocp's return measured 0.35-0.5 ms
on the trench (SNOPT's fits DEADLINE_RESERVE_S), and its steps between rollouts vary more
than twice their median: with 0.3 ms its stopped solves returned up to 0.8 ms late."""


def make_solver(settings: Snopt | Ipopt, timing: TimingSettings,
                iteration_limit: int | None = None):
    """The solver and its options, as recorded in the run's scenario (iteration_limit: instead
    of settings.max_iterations; timing.deadline_s: the solver's backstop time limit)."""
    options = SolverOptions()
    limit = settings.max_iterations if iteration_limit is None else iteration_limit
    if isinstance(settings, Snopt):
        solver = SnoptSolver()
        options.SetOption(solver.id(), "Major iterations limit", limit)
        options.SetOption(solver.id(), "Major optimality tolerance", settings.optimality_tolerance)
        options.SetOption(solver.id(), "Major feasibility tolerance", 1e-6)
        # No finite-difference check of the gradients at every solve (one extra rollout each):
        # tests/test_nmpc_controller.py checks them against finite differences instead.
        options.SetOption(solver.id(), "Verify level", -1)
        # SNOPT formats its iteration log even when no print file is open.
        options.SetOption(solver.id(), "Major print level", 0)
        options.SetOption(solver.id(), "Minor print level", 0)
        if math.isfinite(timing.deadline_s):
            # A backstop (CPU seconds, checked per iteration): ShootingProblem's wall-clock
            # check before every rollout is what holds the deadline.
            options.SetOption(solver.id(), "Time limit", timing.deadline_s)
    elif isinstance(settings, Ipopt):
        solver = IpoptSolver()
        options.SetOption(solver.id(), "max_iter", limit)
        options.SetOption(solver.id(), "tol", settings.optimality_tolerance)
        options.SetOption(solver.id(), "print_level", 0)
        options.SetOption(solver.id(), "hessian_approximation", "limited-memory")
        if math.isfinite(timing.deadline_s):  # a backstop, as SNOPT's time limit
            options.SetOption(solver.id(), "max_wall_time", timing.deadline_s)
    else:
        raise ValueError(f"Nmpc.solver = {settings!r}: accepted !Snopt or !Ipopt")
    return solver, options


@dataclass
class _Preconditioned:
    """The problem being solved and the change of variables u = start + transform z."""

    problem: ShootingProblem
    start: np.ndarray
    transform: np.ndarray

    @classmethod
    def at(cls, problem: ShootingProblem, start) -> _Preconditioned:
        start = np.asarray(start, dtype=float)
        factor = np.linalg.cholesky(problem.gauss_newton_hessian(start))
        transform = np.linalg.inv(factor).T
        if not np.all(np.isfinite(transform)):
            # The start's rollout diverged (into an end stop, model.prediction). Drake's check of
            # the box's coefficients would raise SystemExit, which ends the simulation; solve_ocp
            # applies the shifted plan on a LinAlgError.
            raise np.linalg.LinAlgError("the preconditioner at the start is not finite (its "
                                        "rollout diverged)")
        return cls(problem, start, transform)

    def inputs_from(self, z) -> np.ndarray:
        return self.start + self.transform @ z


class DrakeNlpBackend:
    """SNOPT or IPOPT on the preconditioned programs (settings: nmpc_settings.Snopt or Ipopt).

    With SNOPT and the box-only program, a solve not converged after
    `preconditioner_refresh_iterations` major iterations is restarted from its iterate with the
    Gauss-Newton preconditioner recomputed there, within `max_iterations` in total. SNOPT's
    quasi-Newton Hessian, learnt from the start, degrades on the long walks through the
    friction's and deadband's non-convex valleys near velocity reversals; the Gauss-Newton one
    at the iterate is a better start. The program with the joint-range constraint is not
    restarted: a restart also drops SNOPT's estimate of the constraint's multipliers, and near
    an active limit that moved solves into worse local minima.
    """

    counts_iterations = False

    def __init__(self, ocp: Ocp, settings: Snopt | Ipopt, timing: TimingSettings):
        self._ocp = ocp
        self._settings, self._timing = settings, timing
        self.deadline_reserve_s = (IPOPT_DEADLINE_RESERVE_S if isinstance(settings, Ipopt)
                                   else DEADLINE_RESERVE_S)
        """What the problems this backend solves keep free before their deadline."""
        self._solver, options = make_solver(settings, timing)
        self._options = {settings.max_iterations: options}  # by iteration limit
        self._active: _Preconditioned | None = None
        self._programs = {constrained: self._make_program(constrained)
                          for constrained in (False, True)}

    def solver_options(self) -> dict:
        return self._options[self._settings.max_iterations].options

    # MathematicalProgram callbacks: read the values and the incoming gradient, return one
    # AutoDiffXd per output with the chain rule applied (much faster than AutoDiffXd arithmetic).
    def _cost_callback(self, z):
        active = self._active
        if z.dtype != object:
            return active.problem.cost(active.inputs_from(z))
        values, d_z = ExtractValue(z).ravel(), ExtractGradient(z)
        cost, gradient = active.problem.cost_and_gradient(active.inputs_from(values))
        return AutoDiffXd(cost, (gradient @ active.transform) @ d_z)

    def _joint_callback(self, z):
        active = self._active
        if z.dtype != object:
            return active.problem.trajectory(active.inputs_from(z))[0]
        values, d_z = ExtractValue(z).ravel(), ExtractGradient(z)
        theta, sens = active.problem.trajectory(active.inputs_from(values))
        return InitializeAutoDiff(theta, (sens @ active.transform) @ d_z)[:, 0]

    def _make_program(self, joint_range_constraint: bool):
        """The program in the preconditioned variables z, with or without the joint-range
        constraint: (program, z, the input box whose coefficients each solve sets)."""
        nc, np_ = self._ocp.control_horizon, self._ocp.prediction_horizon
        prog = MathematicalProgram()
        z = prog.NewContinuousVariables(nc, "z")
        box = prog.AddLinearConstraint(np.eye(nc), -np.ones(nc), np.ones(nc), z)
        prog.AddCost(self._cost_callback, vars=z)
        if joint_range_constraint:
            lo, hi = self._ocp.joint_range
            prog.AddConstraint(self._joint_callback, lb=np.full(np_, lo), ub=np.full(np_, hi),
                               vars=z, description="joint_range")
        return prog, z, box

    def _options_for(self, iteration_limit: int):
        if iteration_limit not in self._options:
            self._options[iteration_limit] = make_solver(self._settings, self._timing,
                                                         iteration_limit)[1]
        return self._options[iteration_limit]

    def solve_program(self, problem: ShootingProblem, start, constrained: bool) -> ProgramResult:
        settings = self._settings
        prog, z, box = self._programs[constrained]
        refresh = getattr(settings, "preconditioner_refresh_iterations", 0)  # SNOPT's only
        if refresh == 0 or constrained:
            refresh = settings.max_iterations
        budget = settings.max_iterations
        previous = None  # the last restart's iteration-limited iterate
        self._active = _Preconditioned.at(problem, start)
        try:
            while True:
                limit = min(refresh, budget)
                budget -= limit
                active = self._active
                lo, hi = INPUT_BOUNDS
                box.evaluator().UpdateCoefficients(active.transform, lo - active.start,
                                                   hi - active.start)
                result = self._solver.Solve(prog, np.zeros(active.start.size),
                                            self._options_for(limit))
                plan = active.inputs_from(result.GetSolution(z))
                finite = bool(np.all(np.isfinite(plan)))
                status = result.get_solution_result().name
                if previous is not None and not (finite and (result.is_success()
                                                             or status == "kIterationLimit")):
                    # A restart that failed outright: the iterate it started from still stands.
                    plan, status, finite = previous, "kIterationLimit", True
                    break
                if status != "kIterationLimit" or budget == 0 or not finite:
                    break
                previous = np.clip(plan, *INPUT_BOUNDS)
                self._active = _Preconditioned.at(problem, previous)
        finally:
            self._active = None
        success = result.is_success() and finite
        return ProgramResult(plan=plan, success=success, status=status,
                             cost=result.get_optimal_cost() if success else np.nan,
                             iteration_limited=finite and status == "kIterationLimit")
