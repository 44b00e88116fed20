"""The NMPC's optimal control problem (paper eqs. 13-15), stated once for every solver.

- `Ocp`: the problem's constant data: horizons, the weights of eq. (15), the input box, the
  joint range and how it is imposed.
- `OcpData`: what changes from one solve to the next: the measured state, the previewed
  reference and the prediction model's disturbance torque and body pitch.
- `ShootingProblem`: the OCP for one `OcpData`, evaluated by single shooting on the prediction
  model (cost, gradient, Gauss-Newton Hessian, joint-range check). It is made anew for every
  solve, so nothing one solve computes can leak into the next, but what the controller passes
  on through its Context: the previous plan, and for the real-time iteration the linearisation
  its preparation phase made (`prepared`).
- `OcpBackend`: the small interface a solver implements (solve one program: with or without
  the joint-range constraint, from a given start), and `solve_ocp`, the one procedure around
  it that every backend shares (warm start, when-needed constraint, iteration-limited plans,
  fallback); `PlanResult` is what it returns.
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from dozer_drake.control.records import (DEADLINE, EXCEPTION, FORCED_FAILURE,
                                         NON_FINITE_MEASUREMENT)
from dozer_drake.model.tracking_cost import tracking_cost_and_gradient
from dozer_drake.nmpc_settings import OcpSettings

_LOG = logging.getLogger(__name__)

INPUT_BOUNDS = (-1.0, 1.0)
"""u in [-1, 1] (paper Sec. III): the valve's two extreme openings."""


DEADLINE_RESERVE_S = 0.3e-3
"""Kept free before the deadline for winding a stopped solve down: the solver's return from
the raised `DeadlineReached` (SNOPT through Drake's wrapper), the result's checks and the
record (a few hundred us in Python). A backend may keep more (`deadline_reserve_s`)."""


class DeadlineReached(Exception):
    """Raised by `ShootingProblem` in place of a rollout that would end past its deadline."""


def all_finite(*values) -> bool:
    """Whether every entry of every array (or number) is finite."""
    return all(np.isfinite(value).all() for value in values)


def inside_joint_range(theta, joint_range) -> bool:
    """Whether predicted joint angles are all finite and inside [lo, hi]."""
    lo, hi = joint_range
    return bool(np.all(np.isfinite(theta)) and np.all((theta >= lo) & (theta <= hi)))


def shifted_plan(previous_plan) -> np.ndarray:
    """The previous plan shifted by one sample, its last input held, clipped to the box: the
    warm start of every solve and the plan applied when a solve fails."""
    previous_plan = np.asarray(previous_plan, dtype=float)
    return np.clip(np.append(previous_plan[1:], previous_plan[-1]), *INPUT_BOUNDS)


def delayed_reference(reference, fraction: float) -> np.ndarray:
    """The reference theta1_ref(t0 + (j + fraction) Ts), j = 1..Np, from its values at
    t0 + j Ts: linear between samples, extrapolated linearly past the last (fraction in
    [0, 1]: a computation delay of fraction Ts shifts the horizon by as much)."""
    reference = np.asarray(reference, dtype=float)
    if fraction == 0.0:
        return reference.copy()
    following = np.append(reference[1:], 2.0 * reference[-1] - reference[-2]
                          if reference.size > 1 else reference[-1])
    return (1.0 - fraction) * reference + fraction * following


def predicted_reference(reference, previous_reference=None) -> np.ndarray:
    """The reference the next sample's solve is predicted to see: this one shifted by a sample
    (`delayed_reference` by 1) plus the drift the last sample brought, reference -
    shift(previous_reference). The preview of a pitching body drifts (the previewer holds the
    pitch over the horizon) and its drift changes slowly: on the trench, repeating it cuts the
    prediction's error from 2.0 to 0.24 mrad. Without a previous reference (None or NaN): the
    shift alone."""
    shifted = delayed_reference(reference, 1.0)
    if previous_reference is None or not all_finite(previous_reference):
        return shifted
    return shifted + (np.asarray(reference, dtype=float)
                      - delayed_reference(previous_reference, 1.0))


@dataclass(frozen=True)
class Ocp:
    """Single-shooting OCP of eqs. (13)-(15) over the Nc inputs u_0..u_{Nc-1}.

    J = sum_{k=1}^{Np-1} Q q^{k-1} (ref_k - theta_k)^2 + sum_{n=1}^{Nc-1} R (u_{n-1} - u_n)^2
        + W (ref_Np - theta_Np)^2,
    the input held at u_{Nc-1} after the control horizon (so eq. 15's n = Nc term is zero),
    subject to u in [-1, 1] and theta_k inside the stroke's joint range. The weights carry the
    settings' `cost_scale` (OcpSettings), which leaves the minimiser unchanged and puts the
    values near one for the solvers' tolerances.
    """

    prediction_horizon: int
    control_horizon: int
    error_weights: np.ndarray
    """Q q^(k-1) for k = 1..Np-1 and W at k = Np, times cost_scale."""
    input_weight: float
    """R times cost_scale."""
    joint_range: tuple[float, float]
    joint_range_constraint: str = "when_needed"
    """"when_needed": the program without the joint-range constraint first, the one with it
    only if that plan leaves the range; "always": the constrained program every time."""
    difference: np.ndarray = field(init=False, repr=False)
    """D with (D u)_n = u_n - u_{n+1}, n = 0..Nc-2: the input moves that R weighs."""

    def __post_init__(self):
        nc = self.control_horizon
        difference = np.zeros((nc - 1, nc))
        difference[np.arange(nc - 1), np.arange(nc - 1)] = 1.0
        difference[np.arange(nc - 1), np.arange(1, nc)] = -1.0
        object.__setattr__(self, "difference", difference)
        object.__setattr__(self, "joint_range",
                           (float(self.joint_range[0]), float(self.joint_range[1])))

    @classmethod
    def from_settings(cls, settings: OcpSettings, joint_range) -> Ocp:
        """The OCP of its settings (horizons, weights, cost_scale, constraint mode) and the
        stroke's joint range."""
        np_ = settings.prediction_horizon
        k = np.arange(1, np_ + 1)
        weights = settings.q_weight * settings.q_growth ** (k - 1.0)
        weights[-1] = settings.w_weight
        return cls(np_, settings.control_horizon, weights * settings.cost_scale,
                   settings.r_weight * settings.cost_scale, tuple(joint_range),
                   settings.joint_range_constraint)

    @property
    def hessian_floor(self) -> float:
        """Added to the Gauss-Newton Hessian's diagonal: inside the valve's deadband the
        sensitivities nearly vanish and the Hessian would be singular."""
        return 8.0 * self.input_weight + 1e-9


@dataclass(frozen=True)
class OcpData:
    """What one solve is asked: the prediction model's initial state (eq. 14, pressures in
    MPa), theta1_ref at t0 + k Ts for k = 1..Np, and tau_ext and the body pitch held over the
    horizon."""

    x0: np.ndarray
    reference: np.ndarray
    tau_ext: float = 0.0
    pitch: float = 0.0


class ShootingProblem:
    """The OCP for one `OcpData`, evaluated by single shooting on the prediction model.

    Rollouts with their sensitivities are cached on the last input vector (a solver asks for
    the cost and the constraint at the same point), counted and timed: `rollouts` and
    `model_seconds` are the effort of this problem's solve.

    The deadline (a `time.perf_counter()` instant; inf: none) bounds the solve from inside:
    a rollout that would end later than `reserve_s` before it (judged by twice the
    median time from one rollout's start to the next's, the solver's own work included)
    raises `DeadlineReached` instead, whichever solver asked for it. Every cost
    evaluated at a plan inside the box and the joint range is a candidate for `best_feasible`,
    the plan a stopped solve applies.
    """

    def __init__(self, model, ocp: Ocp, data: OcpData, tracking_cost=tracking_cost_and_gradient,
                 deadline: float = math.inf, prepared=None, state_sensitivity: bool = False,
                 reserve_s: float = DEADLINE_RESERVE_S):
        self.model, self.ocp, self.data = model, ocp, data
        self.reserve_s = float(reserve_s)
        """Kept free before the deadline for winding the solve down (DEADLINE_RESERVE_S)."""
        self.prepared = prepared
        """A linearisation prepared for this solve before its measurement arrived (the
        real-time iteration's preparation phase, control.rti_backend), or None."""
        self.state_sensitivity = state_sensitivity
        """Whether every rollout also computes d theta_k / d x0 (`theta_state_sensitivity`)."""
        self._tracking_cost = tracking_cost
        self._x0 = np.asarray(data.x0, dtype=float)
        self._reference = np.asarray(data.reference, dtype=float)
        self.deadline = float(deadline)
        self.deadline_reached = False
        self._evaluated: list[tuple[float, np.ndarray, np.ndarray]] = []
        """(cost, inputs, theta) of every cost evaluated, for `best_feasible`."""
        self.rollouts = 0
        self.model_seconds = 0.0
        self._steps_s: list[float] = []
        """The time from each rollout's start to the next's (the solver's own work between
        them included)."""
        self._last_start: float | None = None
        self._cache_key, self._cache = None, None

    def _next_step_estimate_s(self) -> float:
        """What the next rollout and the solver's work before it may take: twice the median
        step so far, or twice the mean rollout while fewer than three steps are known. A
        median, not the longest or the mean: one preemption of the process would otherwise
        stop the rest of the solve long before the deadline."""
        if len(self._steps_s) >= 3:
            # statistics.median: a few us on these short lists, where np.median's overhead
            # (~10 us) before every rollout was a visible part of a 2 ms solve.
            return 2.0 * statistics.median(self._steps_s)
        return 2.0 * self.model_seconds / max(self.rollouts, 1)

    def remaining_s(self) -> float:
        """Seconds left before the deadline, less the reserve for winding down."""
        return self.deadline - self.reserve_s - time.perf_counter()

    def trajectory(self, inputs):
        """Predicted theta_1..theta_Np and d theta_k / d u_j, cached on the last inputs."""
        key = np.asarray(inputs, dtype=float).tobytes()
        if key != self._cache_key:
            start = time.perf_counter()
            if self._last_start is not None:
                self._steps_s.append(start - self._last_start)
            remaining = self.remaining_s()
            if remaining < math.inf and remaining < self._next_step_estimate_s():
                self.deadline_reached = True
                raise DeadlineReached(f"{self.rollouts} rollouts done")
            self._last_start = start
            arguments = (self._x0, inputs, self.ocp.prediction_horizon, self.data.tau_ext,
                         self.data.pitch)
            if self.state_sensitivity:
                states, sens, state_sens = self.model.rollout_with_state_sensitivity(
                    *arguments)
                self._state_sens = np.ascontiguousarray(state_sens[:, 0, :])
            else:
                states, sens = self.model.rollout_with_sensitivity(*arguments)
            self.model_seconds += time.perf_counter() - start
            self._cache_key = key
            self._cache = (np.ascontiguousarray(states[:, 0]),
                           np.ascontiguousarray(sens[:, 0, :]))
            self.rollouts += 1
        return self._cache

    def theta_state_sensitivity(self, inputs) -> np.ndarray:
        """d theta_k / d x0 (Np x 6) at the inputs (a problem made with state_sensitivity)."""
        if not self.state_sensitivity:
            raise ValueError("ShootingProblem.theta_state_sensitivity needs a problem made "
                             "with state_sensitivity=True")
        self.trajectory(inputs)
        return self._state_sens

    def cost_and_gradient(self, inputs):
        inputs = np.ascontiguousarray(inputs, dtype=float)
        theta, sens = self.trajectory(inputs)
        cost, gradient = self.cost_and_gradient_of(theta, sens, inputs)
        # Kept unchecked: only a stopped solve asks which was the best feasible one.
        self._evaluated.append((cost, inputs.copy(), theta))
        return cost, gradient

    def cost_and_gradient_of(self, theta, sens, inputs):
        """Eq. (15)'s cost and its gradient at the inputs for given predicted angles theta and
        their sensitivities d theta / d u (from a rollout, or a linearisation of one)."""
        inputs = np.ascontiguousarray(inputs, dtype=float)
        gradient = np.empty(inputs.size)
        cost = float(self._tracking_cost(np.ascontiguousarray(theta),
                                         np.ascontiguousarray(sens), self._reference, inputs,
                                         self.ocp.error_weights, self.ocp.input_weight,
                                         gradient))
        return cost, gradient

    @property
    def best_feasible(self) -> tuple[float, np.ndarray] | None:
        """(cost, plan) of the cheapest evaluated plan inside the box and the joint range."""
        for cost, inputs, theta in sorted(self._evaluated, key=lambda item: item[0]):
            if (np.isfinite(cost) and np.all(np.abs(inputs) <= INPUT_BOUNDS[1])
                    and inside_joint_range(theta, self.ocp.joint_range)):
                return cost, inputs
        return None

    def cost(self, inputs) -> float:
        return self.cost_and_gradient(inputs)[0]

    def gauss_newton_hessian(self, inputs) -> np.ndarray:
        """2 S^T diag(w) S + 2 R D^T D at the inputs, plus the floor on its diagonal."""
        return self.gauss_newton_hessian_of(self.trajectory(inputs)[1])

    def gauss_newton_hessian_of(self, sens) -> np.ndarray:
        """`gauss_newton_hessian` for given sensitivities S = d theta / d u."""
        ocp = self.ocp
        hessian = 2.0 * sens.T @ (ocp.error_weights[:, None] * sens)
        hessian += 2.0 * ocp.input_weight * ocp.difference.T @ ocp.difference
        return hessian + ocp.hessian_floor * np.eye(hessian.shape[0])

    def gauss_newton_warm_start(self, inputs, steps: int) -> np.ndarray:
        """Up to `steps` Gauss-Newton steps from `inputs` on the box-only problem, each clipped
        to the box and kept only if it lowers the cost.

        The shifted plan is typically far costlier than the optimum (the new last sample
        enters at the large weight Q q^(Np-2), where the previous plan weighed it by W); a
        step, one rollout and no solver iteration, brings it much closer. The solver still
        solves the full problem from there."""
        plan = np.clip(np.asarray(inputs, dtype=float), *INPUT_BOUNDS)
        for _ in range(steps):
            cost, gradient = self.cost_and_gradient(plan)
            step = -np.linalg.solve(self.gauss_newton_hessian(plan), gradient)
            candidate = np.clip(plan + step, *INPUT_BOUNDS)
            if not self.cost(candidate) < cost:
                break
            plan = candidate
        return plan

    def within_joint_range(self, inputs) -> bool:
        """Whether the plan's predicted theta_1..theta_Np stay inside the joint range."""
        return inside_joint_range(self.trajectory(inputs)[0], self.ocp.joint_range)

    def improves(self, plan, warm) -> bool:
        """Whether an iteration-limited plan is feasible and cheaper than the warm start."""
        return self.within_joint_range(plan) and self.cost(plan) < self.cost(warm)


@dataclass(kw_only=True)
class ProgramResult:
    """One program solved by a backend."""

    plan: np.ndarray
    success: bool
    """The solver reports success and the plan is finite."""
    status: str
    cost: float
    iteration_limited: bool
    """The solver stopped at its iteration limit with a finite plan."""
    iterations: int | None = None
    """The solver's iteration count where it reports one (else None)."""
    solver_ms: float = 0.0
    """The solver's own time for the program as it reports it (acados's time_tot), 0 where
    it reports none."""


class OcpBackend(Protocol):
    """A solver of the OCP: one program (box only, or box and joint range) from a start.

    Optional members, read with getattr by solve_ocp and the controller:
      always_constrained: the joint range is in every program (no when-needed check);
      deadline_reserve_s: what the problems keep free before their deadline to wind down
        (else DEADLINE_RESERVE_S);
      prepares, prepare(problem, start), prepared_vector(prepared),
        prepared_from_vector(vector): a real-time iteration's preparation phase on a
        predicted problem after each command, and how its result is kept in the controller's
        Context (a fixed-size vector; None <-> the vector of none), for the next solve's
        `problem.prepared`.
    """

    counts_iterations: bool
    """True if the solver's iterations measure its effort (the peer's IPOPT); False if the
    prediction model's rollouts do (the Drake solvers, which call it for every evaluation)."""

    def solve_program(self, problem: ShootingProblem, start: np.ndarray,
                      constrained: bool) -> ProgramResult: ...

    def solver_options(self) -> dict:
        """Every option the solver is given, for the run's records."""
        ...


@dataclass(kw_only=True)
class PlanResult:
    """What a solve of the OCP returns: the plan to apply and how it was reached."""

    plan: np.ndarray
    """u_0..u_{Nc-1} in the box, always finite (the shifted previous plan on a fallback)."""
    success: bool
    status: str
    cost: float
    fallback: bool
    """The solve's result was not used: the shifted previous plan was applied."""
    inexact: bool
    """An iteration-limited plan, feasible and better than the warm start, was applied."""
    effort: int
    """Rollouts of the prediction model, or the solver's iterations (OcpBackend)."""
    model_ms: float
    joint_constrained: bool
    deadline_stop: bool = False
    """The solve was stopped at its deadline (see solve_ocp)."""
    solver_ms: float = 0.0
    """The solver's own time over the programs solved (ProgramResult.solver_ms)."""


def forced_failure(previous_plan) -> PlanResult:
    """A solve that failed without running (a fault injected by the scenario): the shifted
    previous plan, recorded as a fallback with status FORCED_FAILURE."""
    return PlanResult(plan=shifted_plan(previous_plan), success=False, status=FORCED_FAILURE,
                      cost=math.nan, fallback=True, inexact=False, effort=0, model_ms=0.0,
                      joint_constrained=False)


def solve_ocp(backend: OcpBackend, problem: ShootingProblem, previous_plan,
              gauss_newton_steps: int) -> PlanResult:
    """One NMPC solve: the program without the joint-range constraint from the shifted previous
    plan refined by `gauss_newton_steps` Gauss-Newton steps, and the constrained program from
    the shifted plan itself if that plan leaves the range (or always, by the OCP's mode). An
    iteration-limited plan is applied if feasible and better than the shifted plan; any other
    failure, a non-finite measurement or an exception applies the shifted plan instead."""
    warm = shifted_plan(previous_plan)
    data = problem.data
    success, status, plan, cost = False, NON_FINITE_MEASUREMENT, warm, np.nan
    inexact = constrained = False
    iterations, solver_ms = 0, 0.0

    def solve(start, constrained):
        nonlocal iterations, solver_ms
        result = backend.solve_program(problem, start, constrained)
        iterations += result.iterations or 0
        solver_ms += result.solver_ms
        if not result.success and time.perf_counter() > problem.deadline:
            # The solver's own time limit (a backstop) stopped it: a deadline stop too.
            problem.deadline_reached = True
            raise DeadlineReached(result.status)
        usable = (not result.success and result.iteration_limited
                  and problem.improves(np.clip(result.plan, *INPUT_BOUNDS), warm))
        return result, usable

    if all_finite(data.x0, data.reference, data.tau_ext, data.pitch):
        try:
            constrained = (problem.ocp.joint_range_constraint == "always"
                           or getattr(backend, "always_constrained", False))
            start = warm if constrained else problem.gauss_newton_warm_start(
                warm, gauss_newton_steps)
            result, inexact = solve(start, constrained)
            if not constrained and not problem.within_joint_range(
                    np.clip(result.plan, *INPUT_BOUNDS)):
                constrained = True
                result, inexact = solve(warm, True)
            plan, success, status = result.plan, result.success, result.status
            cost = result.cost if success else np.nan
        except (RuntimeError, np.linalg.LinAlgError, DeadlineReached) as error:
            # Neither a deadline nor a solver's error may stop the machine. SNOPT's wrapper
            # re-raises the callback's DeadlineReached as a RuntimeError.
            success = inexact = False
            if problem.deadline_reached:
                status = DEADLINE
                best = problem.best_feasible
                if best is not None and not np.array_equal(best[1], warm):
                    cost, plan, inexact = best[0], best[1], True
            else:
                status = EXCEPTION
                _LOG.warning("NMPC solve raised %s: %s; the shifted plan is applied",
                             type(error).__name__, error)
    fallback = not (success or inexact)
    if fallback:
        plan = warm
    return PlanResult(plan=np.clip(plan, *INPUT_BOUNDS), success=success, status=status,
                      cost=float(cost), fallback=fallback, inexact=inexact,
                      effort=iterations if backend.counts_iterations else problem.rollouts,
                      model_ms=1e3 * problem.model_seconds, joint_constrained=constrained,
                      solver_ms=solver_ms,
                      deadline_stop=problem.deadline_reached)
