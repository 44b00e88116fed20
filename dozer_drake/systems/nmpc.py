"""NmpcController: the paper's NMPC (Sec. III, eqs. 13-15) as a periodic Drake LeafSystem."""

from __future__ import annotations

import gc
import math
import time

import numpy as np
from pydrake.systems.framework import LeafSystem

from dozer_drake.control.backends import make_backend
from dozer_drake.control.ocp import (DEADLINE_RESERVE_S, Ocp, OcpData, ShootingProblem,
                                     all_finite, delayed_reference, forced_failure,
                                     predicted_reference, shifted_plan, solve_ocp)
from dozer_drake.control.records import SolveRecord, no_solve_yet
from dozer_drake.model.backends import make_prediction_model
from dozer_drake.model.prediction import model_state
from dozer_drake.model.tracking_cost import tracking_cost_and_gradient
from dozer_drake.nmpc_settings import Nmpc


class NmpcController(LeafSystem):
    """Periodic NMPC at Ts with a zero-order-hold output.

    At every t_k = k Ts it solves eqs. (13)-(15) from the measured state (`control.ocp`, with
    the backend of nmpc.solver), warm-started from the previous plan shifted by one sample,
    and holds u_0 until t_{k+1}. A solve stopped by its iteration limit applies its plan if
    that is feasible and cheaper than the warm start (an "inexact" solve); any other failed
    solve, a non-finite solution or a non-finite measurement applies the shifted previous plan
    instead and is recorded as a fallback; a NaN never reaches the output.

    A solve returns by nmpc.timing.deadline_s after it starts (`control.ocp.solve_ocp`; a solve
    stopped there is recorded as a deadline stop). When its command acts is
    nmpc.timing.command_timing:
      "start": at t_k, as if computing took no time (the zero-order hold above);
      "next_sample": at t_{k+1}: the command waits a sample in a pending state;
      "measured": at t_k plus the solve's wall time, rounded up to a grid of
        command_release_period_ms offset by half a period from the samples: a second periodic
        update on that grid releases the pending command once its time has come. Drake's
        events are periodic (a release at a per-solve instant would need a witness function
        and the integrator's root finding); a fine grid keeps the delay's error below one
        period, and the applied delay (the release instant - t_k) is what the record keeps.
    With a delayed command and nmpc.timing.delay_compensation, the solve starts from the state
    predicted at the instant its command will act (the prediction model over the expected
    delay with the command held until then: Ts for next_sample, the previous solve's applied
    delay for measured), against the reference shifted by as much.

    Everything a run changes lives in the Context: the held command, the plan and the record
    of the latest solve are discrete state (with a delayed command also the pending command,
    its release instant and the last applied delay), so one controller serves any number of
    simulations. The diagram logs `solve_record` once per sample (`control.records.SolveLog`
    reads the log back).

    Input ports:
      state: measured [theta1 (rad), theta1_dot (rad/s), p_a (Pa), p_b (Pa), x_v, x_v_dot (1/s)]
        (eq. 14).
      reference: theta1_ref at t_k + j Ts, j = 1..Np (rad), from ReferencePreviewer.
      tau_ext: external joint torque for the prediction model (N m), held over the horizon;
        optional (unconnected: 0, the paper's configuration).
      body_pitch: body pitch for the model's gravity term (rad); optional (unconnected: 0, the
        paper's level-body eq. 1).
      flow_gain: the valve's estimated flow over the model's (`FlowGainObserver`), held over the
        horizon: the model's rated flow is scaled by it; optional (unconnected: 1, the model
        as given).
    Output ports:
      command: the valve command u in [-1, 1], held between samples.
      solve_record: the latest solve's `SolveRecord` as a vector (`SolveRecord.to_vector`);
        time_s is NaN before the first solve.
      planned_commands: the command held now, then the plan's inputs for the next Nc - 1
        samples (what the valve driver plays when a command message is lost, `ValveDriver`).
    With the real-time iteration's preparation (the solver's `preparation`), each update ends,
    once the command is set, with the preparation phase of the next solve: the linearisation at
    the state predicted for the next sample (`prepare`), which that solve's feedback phase uses.

    Discrete state: the applied command (1), the current plan (Nc), the latest record;
    with a delayed command: [pending command, release instant (s; inf once released), applied
    delay of the last solve (s)]; with the RTI's preparation, the prepared linearisation
    (the backend's `prepared_vector`).
    """

    def __init__(self, model_params, nmpc: Nmpc, joint_range,
                 forced_failures: list[tuple[float, float]] = ()):
        """model_params: the controller's machine parameters; nmpc: its settings, each part
        handed to the code that reads it; joint_range: the stroke's (lo, hi) for theta1;
        forced_failures: [start, end) windows (s) in which every solve fails (a fault
        injected by the scenario, `fault_settings.SolverFailure`)."""
        super().__init__()
        self._forced_failures = [tuple(map(float, w)) for w in forced_failures]
        self.nmpc = nmpc
        timing = self._timing = nmpc.timing
        self.model = make_prediction_model(model_params, timing.sample_time_s, nmpc.model)
        self.ocp = Ocp.from_settings(nmpc.problem, joint_range)
        self._tracking_cost = tracking_cost_and_gradient
        if nmpc.model.backend == "numba":
            from dozer_drake.model.compiled import compiled_tracking_cost

            self._tracking_cost = compiled_tracking_cost
            # Compile (or load from the disk cache) now, not inside the first timed solve.
            np_, nc = self.ocp.prediction_horizon, self.ocp.control_horizon
            compiled_tracking_cost(np.zeros(np_), np.zeros((np_, nc)), np.zeros(np_),
                                   np.zeros(nc), self.ocp.error_weights, self.ocp.input_weight,
                                   np.zeros(nc))
        self.backend = make_backend(nmpc.solver, self.ocp, self.model, timing)
        # The RTI starts from the shifted plan (always_constrained): it has no warm-start steps.
        self._gauss_newton_steps = getattr(nmpc.solver, "warm_start_gauss_newton_steps", 0)

        self._state_in = self.DeclareVectorInputPort("state", 6)
        self._reference_in = self.DeclareVectorInputPort("reference",
                                                         self.ocp.prediction_horizon)
        self._tau_ext_in = self.DeclareVectorInputPort("tau_ext", 1)
        self._pitch_in = self.DeclareVectorInputPort("body_pitch", 1)
        self._flow_gain_in = self.DeclareVectorInputPort("flow_gain", 1)
        self._command_index = self.DeclareDiscreteState(1)
        self._plan_index = self.DeclareDiscreteState(self.ocp.control_horizon)
        self._record_index = self.DeclareDiscreteState(no_solve_yet())
        self.DeclareStateOutputPort("command", self._command_index)
        self.DeclareStateOutputPort("solve_record", self._record_index)
        self.DeclareVectorOutputPort("planned_commands", self.ocp.control_horizon,
                                     self._calc_planned_commands,
                                     {self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(timing.sample_time_s, 0.0, self._update)
        # Rti and Acados have a preparation phase (acados's only with nlp_solver "rti").
        self._prepares = (getattr(nmpc.solver, "preparation", False)
                          and getattr(self.backend, "prepares", False))
        if self._prepares:
            self._prepared_index = self.DeclareDiscreteState(self.backend.prepared_vector(None))
            # The last solve's reference, for the preview's drift (NaN: none yet).
            self._last_reference_index = self.DeclareDiscreteState(
                np.full(self.ocp.prediction_horizon, math.nan))
        self._release_period_s = 1e-3 * timing.command_release_period_ms
        if timing.command_timing != "start":
            self._pending_index = self.DeclareDiscreteState(np.array([0.0, math.inf, 0.0]))
        if timing.command_timing == "measured":
            self.DeclarePeriodicDiscreteUpdateEvent(self._release_period_s,
                                                    0.5 * self._release_period_s,
                                                    self._release)

    def solver_options(self) -> dict:
        """Every option the backend's solver is given, for the run's records."""
        return self.backend.solver_options()

    def problem_at(self, x0, reference, tau_ext: float = 0.0, pitch: float = 0.0,
                   deadline: float = math.inf, prepared=None,
                   state_sensitivity: bool = False, flow_gain: float = 1.0):
        """The OCP for a model state x0 (pressures in MPa, see prediction.model_state) and a
        reference, as this controller evaluates it (deadline: a time.perf_counter instant;
        flow_gain: the valve's flow over the model's)."""
        return ShootingProblem(self.model.with_flow_gain(flow_gain), self.ocp, OcpData(np.asarray(x0, dtype=float),
                                                             np.asarray(reference, dtype=float),
                                                             float(tau_ext), float(pitch)),
                               self._tracking_cost, deadline, prepared, state_sensitivity,
                               getattr(self.backend, "deadline_reserve_s", DEADLINE_RESERVE_S))

    def initial_state(self, state, reference, tau_ext, pitch, delay_s: float = 0.0,
                      held_command: float = 0.0, flow_gain: float = 1.0):
        """The model state a solve starts from and its reference: the measured state (pressures
        in Pa), or with delay_s > 0 the state predicted delay_s later with held_command acting
        until then, against the reference shifted as far."""
        x0 = model_state(*state)
        if delay_s > 0.0 and all_finite(x0):
            x0 = self.model.with_flow_gain(flow_gain).advance(x0, held_command, delay_s,
                                                              tau_ext, pitch)
            reference = delayed_reference(reference, delay_s / self._timing.sample_time_s)
        return x0, reference

    def solve(self, t: float, state, reference, tau_ext, previous_plan, pitch=0.0,
              delay_s: float = 0.0, held_command: float = 0.0,
              prepared=None, flow_gain: float = 1.0):
        """One NMPC step from a measured state (pressures in Pa): returns (plan, record).
        delay_s: the expected delay before the plan's first input acts, over which the model
        predicts with held_command (0: from the measured state, as command_timing "start").
        prepared: the real-time iteration's linearisation of this solve (`prepare`), or the
        vector that holds it (decoded here, inside the solve's time). flow_gain: the valve's
        flow over the model's (1: the model as given)."""
        plan, record, _ = self._solve(t, state, reference, tau_ext, previous_plan, pitch,
                                      delay_s, held_command, prepared, flow_gain)
        return plan, record

    def _solve(self, t, state, reference, tau_ext, previous_plan, pitch, delay_s,
               held_command, prepared, flow_gain=1.0):
        """`solve`, and the problem it solved (its data: the model state and reference the
        preparation of the next solve predicts from)."""
        start = time.perf_counter()
        if isinstance(prepared, np.ndarray):
            prepared = self.backend.prepared_from_vector(prepared)
        x0, reference = self.initial_state(state, reference, tau_ext, pitch, delay_s,
                                           held_command, flow_gain)
        problem = self.problem_at(x0, reference, tau_ext, pitch,
                                  start + self._timing.deadline_s, prepared,
                                  flow_gain=flow_gain)
        if any(begin <= t < end for begin, end in self._forced_failures):
            result = forced_failure(previous_plan)
        else:
            result = solve_ocp(self.backend, problem, previous_plan, self._gauss_newton_steps)
        record = SolveRecord(time_s=t, wall_ms=1e3 * (time.perf_counter() - start),
                             success=result.success, status=result.status,
                             cost_evaluations=result.effort, cost=result.cost,
                             command=float(result.plan[0]), fallback=result.fallback,
                             inexact=result.inexact, model_ms=result.model_ms,
                             joint_constrained=result.joint_constrained,
                             deadline_stop=result.deadline_stop, prepared=prepared is not None,
                             solver_ms=result.solver_ms)
        return result.plan, record, problem

    def prepare(self, x0, reference, tau_ext, pitch, plan, deadline: float = math.inf,
                previous_reference=None, flow_gain: float = 1.0) -> tuple[object | None, int]:
        """The real-time iteration's preparation phase for the solve one sample after the one
        that started from model state x0 with this reference (the previous solve's:
        previous_reference) and returned `plan`: the linearisation at the predicted state
        f_d(x0, u_0) and the predicted reference (`predicted_reference`), from the shifted
        plan, and the rollouts it took. None if it could not be made by the deadline (a
        time.perf_counter instant) or from a non-finite state."""
        if not all_finite(x0, reference):
            return None, 0
        ts = self._timing.sample_time_s
        predicted = self.model.with_flow_gain(flow_gain).advance(x0, float(plan[0]), ts,
                                                                 tau_ext, pitch)
        problem = self.problem_at(predicted, predicted_reference(reference, previous_reference),
                                  tau_ext, pitch, deadline, state_sensitivity=True,
                                  flow_gain=flow_gain)
        return self.backend.prepare(problem, shifted_plan(plan)), problem.rollouts

    def _calc_planned_commands(self, context, output):
        # The plan's first input acts at its solve's sample with command_timing "start" (and,
        # once released, "measured"), a sample later with "next_sample".
        plan = context.get_discrete_state(self._plan_index).get_value()
        later = plan[:-1] if self._timing.command_timing == "next_sample" else plan[1:]
        output.SetAtIndex(0, context.get_discrete_state(self._command_index).GetAtIndex(0))
        output.get_mutable_value()[1:] = later

    @staticmethod
    def _optional(port, context, default: float = 0.0) -> float:
        return float(port.Eval(context)[0]) if port.HasValue(context) else default

    def _update(self, context, discrete_state):
        # Python's cyclic garbage collector is kept out of the solve and its preparation: a
        # full collection of this process took 29 ms (measured), which would miss the
        # deadline; it runs at the next allocation after the update instead.
        collecting = gc.isenabled()
        gc.disable()
        try:
            self._solve_and_prepare(context, discrete_state)
        finally:
            if collecting:
                gc.enable()

    def _solve_and_prepare(self, context, discrete_state):
        begin = time.perf_counter()
        timing, t = self._timing.command_timing, context.get_time()
        command = context.get_discrete_state(self._command_index).GetAtIndex(0)
        delay_s = 0.0
        if timing != "start":
            pending, release, last_delay = context.get_discrete_state(
                self._pending_index).CopyToVector()
            if release <= t + 1e-9:  # a command not released before this sample acts now
                command = pending
            # The command that acts until this solve's one does, and when that will be.
            delay_s = self._timing.sample_time_s if timing == "next_sample" else last_delay
        delay_s = delay_s if self._timing.delay_compensation else 0.0
        state, reference = self._state_in.Eval(context), self._reference_in.Eval(context)
        tau_ext, pitch = (self._optional(self._tau_ext_in, context),
                          self._optional(self._pitch_in, context))
        flow_gain = self._optional(self._flow_gain_in, context, 1.0)
        prepared = (context.get_discrete_state(self._prepared_index).CopyToVector()
                    if self._prepares else None)
        plan, record, problem = self._solve(
            t, state, reference, tau_ext,
            context.get_discrete_state(self._plan_index).CopyToVector(), pitch, delay_s,
            command, prepared, flow_gain)
        if timing == "start":
            command = plan[0]
        else:
            if timing == "next_sample":
                applied_delay = self._timing.sample_time_s
            else:
                period = self._release_period_s
                ticks = max(0, math.ceil((1e-3 * record.wall_ms - 0.5 * period) / period))
                applied_delay = (0.5 + ticks) * period
            record.delay_ms = 1e3 * applied_delay
            discrete_state.get_mutable_vector(self._pending_index).SetFromVector(
                [plan[0], t + applied_delay, applied_delay])
        discrete_state.get_mutable_vector(self._command_index).SetAtIndex(0, command)
        discrete_state.get_mutable_vector(self._plan_index).SetFromVector(plan)
        if self._prepares:  # the command is out: prepare the next solve
            preparation_start = time.perf_counter()
            # By the next sample less the feedback's own deadline.
            window = self._timing.sample_time_s - self._timing.deadline_s
            next_prepared, record.preparation_rollouts = self.prepare(
                problem.data.x0, problem.data.reference, tau_ext, pitch, plan,
                begin + window if math.isfinite(window) else math.inf,
                context.get_discrete_state(self._last_reference_index).CopyToVector(),
                flow_gain)
            discrete_state.get_mutable_vector(self._last_reference_index).SetFromVector(
                problem.data.reference)
            discrete_state.get_mutable_vector(self._prepared_index).SetFromVector(
                self.backend.prepared_vector(next_prepared))
            record.preparation_ms = 1e3 * (time.perf_counter() - preparation_start)
            if next_prepared is not None:  # a solver that times itself (acados)
                record.preparation_solver_ms = getattr(self.backend, "solver_time_ms",
                                                       lambda: 0.0)()
        discrete_state.get_mutable_vector(self._record_index).SetFromVector(record.to_vector())

    def _release(self, context, discrete_state):
        """command_timing "measured": the pending command acts once its release instant has
        come (at the first tick of the release grid at or after t_k + wall time)."""
        pending, release, last_delay = context.get_discrete_state(
            self._pending_index).CopyToVector()
        if release <= context.get_time() + 1e-9:
            discrete_state.get_mutable_vector(self._command_index).SetAtIndex(0, pending)
            discrete_state.get_mutable_vector(self._pending_index).SetFromVector(
                [pending, math.inf, last_delay])
