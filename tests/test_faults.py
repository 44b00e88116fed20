"""Faults as scenario data (`fault_settings`), their injection at the machine/controller boundary
(`systems.fault_injection`), the controller's input checks and safe state
(`systems.input_monitor`), and what a faulty run does, each against an outcome derived from the
settings (the checks' ages and sample times, the watchdog and the spool's own dynamics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

import dozer_drake
from dozer_drake.analysis.metrics import compute_metrics
from dozer_drake.fault_settings import (
    FaultHandling,
    MessageCorrupt,
    MessageDelay,
    MessageLoss,
    MessageRepeat,
    SensorDropout,
    SensorFreeze,
    SensorNan,
    SensorSpike,
)
from dozer_drake.loading import load_scenario
from dozer_drake.systems.fault_injection import FaultInjector, SampleStamp, sample_stamp
from dozer_drake.systems.input_monitor import (
    ACCELERATION_BOUND,
    GAP,
    JUMP,
    NAN,
    OK,
    PEER_LOST,
    RANGE,
    STALE,
    consecutive_fallbacks,
    FALLBACK,
    InputMonitor,
)
from dozer_drake.control.records import RECORD_SIZE

H = 0.01  # sensor period (s)
TS = 0.04  # controller sample time (s)


# --- the faults: section -------------------------------------------------------------------

def test_faults_load_as_tagged_entries_and_dump_back():
    from dozer_drake.scenario import dump_scenario

    scenario = load_scenario(data="""
faults:
  - !SensorDropout {sensor: joint, start_s: 1.0, end_s: 1.5}
  - !MessageLoss {channel: valve_command, probability: 0.3}
  - !SolverFailure {start_s: 2.0, end_s: 2.2}
  - !ProcessKill {process: machine, at_s: 3.0}
""")
    kinds = [type(f).__name__ for f in scenario.faults]
    assert kinds == ["SensorDropout", "MessageLoss", "SolverFailure", "ProcessKill"]
    assert scenario.faults[1].end_s == math.inf  # to the end by default
    assert load_scenario(data=dump_scenario(scenario)).faults == scenario.faults


@pytest.mark.parametrize("entry, field", [
    ("!SensorNan {sensor: jont, start_s: 1, end_s: 2}", "SensorNan.sensor"),
    ("!SensorFreeze {sensor: joint, start_s: 2, end_s: 1}", "SensorFreeze.end_s"),
    ("!SensorDropout {sensor: joint, start_s: -1, end_s: 1}", "SensorDropout.start_s"),
    ("!MessageLoss {channel: joint, probability: 1.5}", "MessageLoss.probability"),
    ("!MessageDelay {channel: valve_command, delay_s: 0}", "MessageDelay.delay_s"),
    ("!MessageCorrupt {channel: nowhere}", "MessageCorrupt.channel"),
    ("!SensorSpike {sensor: joint, magnitude: 0}", "SensorSpike.magnitude"),
    ("!ProcessKill {process: plant, at_s: 1}", "ProcessKill.process"),
])
def test_a_fault_out_of_range_is_a_one_line_error_naming_its_field(entry, field):
    with pytest.raises(ValueError) as error:
        load_scenario(data=f"faults:\n  - {entry}\n")
    message = str(error.value)
    assert message.startswith(field) and "accepted" in message and "\n" not in message


def test_fault_handling_settings_out_of_range_name_the_field():
    for name, value in [("coast_s", -1.0), ("max_age_periods", 0.5), ("freeze_s", 0.0),
                        ("max_fallback_samples", -1), ("jump_rad", 2.0)]:
        with pytest.raises(ValueError, match=f"^FaultHandling.{name} "):
            FaultHandling(**{name: value})


def test_a_solver_failure_needs_the_nmpc():
    with pytest.raises(ValueError, match="^Scenario.faults"):
        load_scenario("plant_stationary", overrides={
            "faults": "[!SolverFailure {start_s: 1, end_s: 2}]"})


# --- the injector, on a ramp signal --------------------------------------------------------

def _injected(faults, t_end=1.0, size=2):
    """The injector's output on the signal [t, 2t] with its sample stamp, at every sample
    time t_j (evaluated just after each sample's update)."""
    builder = DiagramBuilder()
    ramp = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        [0.0, 10.0], np.array([[0.0, 10.0], [0.0, 20.0]])[:size])))
    stamp = builder.AddSystem(SampleStamp(H))
    injector = builder.AddSystem(FaultInjector(size, H, list(enumerate(faults)), 7, 1))
    builder.Connect(ramp.get_output_port(), injector.GetInputPort("value"))
    builder.Connect(stamp.get_output_port(), injector.GetInputPort("stamp"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = injector.GetMyContextFromRoot(simulator.get_mutable_context())
    rows = []
    for j in range(round(t_end / H)):
        simulator.AdvanceTo(j * H + 1e-6)
        rows.append(np.concatenate([[j * H], injector.GetOutputPort("value").Eval(context),
                                    injector.GetOutputPort("stamp").Eval(context)]))
    return np.array(rows)  # t, value (size), sequence, stamp time


def test_without_a_fault_in_its_window_a_message_passes_unchanged():
    rows = _injected([SensorNan(sensor="joint", start_s=0.5, end_s=0.6)])
    outside = (rows[:, 0] < 0.5 - 1e-9) | (rows[:, 0] > 0.6 - 1e-9)
    np.testing.assert_allclose(rows[outside, 1], rows[outside, 0] + 1e-6, atol=1e-12)
    np.testing.assert_allclose(rows[outside, 3], np.round(rows[outside, 0] / H) + 1)


def test_a_dropout_delivers_the_last_message_before_it_and_a_freeze_its_value_freshly():
    dropout = _injected([SensorDropout(sensor="joint", start_s=0.5, end_s=0.6)])
    inside = (dropout[:, 0] > 0.5 - 1e-9) & (dropout[:, 0] < 0.6 - 1e-9)
    # The message of t = 0.49 (sample 50): value 0.49, its own stamp.
    assert np.allclose(dropout[inside, 1], 0.49) and np.all(dropout[inside, 3] == 50)
    assert np.allclose(dropout[inside, 4], 0.49)
    freeze = _injected([SensorFreeze(sensor="joint", start_s=0.5, end_s=0.6)])
    assert np.allclose(freeze[inside, 1], 0.49)
    np.testing.assert_allclose(freeze[inside, 3], np.round(freeze[inside, 0] / H) + 1)


def test_nan_spike_and_corruption_change_the_values_only():
    window = dict(start_s=0.5, end_s=0.6)
    nan = _injected([SensorNan(sensor="joint", **window)])
    spike = _injected([SensorSpike(sensor="joint", index=1, magnitude=0.25, **window)])
    corrupt = _injected([MessageCorrupt(channel="joint", index=0, value=-3.0, **window)])
    inside = (nan[:, 0] > 0.5 - 1e-9) & (nan[:, 0] < 0.6 - 1e-9)
    assert np.all(np.isnan(nan[inside, 1:3]))
    np.testing.assert_allclose(spike[inside, 2], 2 * (spike[inside, 0] + 1e-6) + 0.25)
    assert np.all(corrupt[inside, 1] == -3.0)
    for rows in (nan, spike, corrupt):  # stamps fresh
        np.testing.assert_allclose(rows[:, 3], np.round(rows[:, 0] / H) + 1)


def test_a_delay_delivers_the_message_sent_that_long_before_and_a_repeat_the_previous():
    delay = _injected([MessageDelay(channel="joint", start_s=0.5, end_s=0.6, delay_s=0.05)])
    inside = (delay[:, 0] > 0.5 - 1e-9) & (delay[:, 0] < 0.6 - 1e-9)
    np.testing.assert_allclose(delay[inside, 4], delay[inside, 0] - 0.05, atol=1e-12)
    repeat = _injected([MessageRepeat(channel="joint", start_s=0.5, end_s=0.6)])
    assert np.all(repeat[inside, 3] == 50)


def test_message_loss_drops_about_its_probability_of_messages():
    rows = _injected([MessageLoss(channel="joint", probability=0.3)], t_end=4.0, size=1)
    new = np.diff(rows[:, 2]) > 0  # a new sequence arrived at this sample
    lost = 1.0 - np.mean(new)
    n = new.size
    assert abs(lost - 0.3) < 4 * math.sqrt(0.3 * 0.7 / n)  # 4 sigma of a binomial
    assert lost > 0.1


# --- the monitor ---------------------------------------------------------------------------

def _monitor(value, stamp, t, settings=FaultHandling(), rate_pair=None, previous=None):
    """An InputMonitor of [theta, theta_dot] that checked `previous` (sample 1) at t = 0,
    checked once at t."""
    monitor = InputMonitor(2, H, TS, [-1.0, -10.0], [1.0, 10.0], settings, False, rate_pair)
    context = monitor.CreateDefaultContext()
    monitor.GetInputPort("value").FixValue(context, previous if previous is not None
                                           else value)
    monitor.GetInputPort("stamp").FixValue(context, [1.0, 0.0])
    monitor.initialize(context)
    # Checks (the monitor's one periodic update): of the previous message at t = 0, then of
    # this one at t.
    context.SetDiscreteState(monitor.EvalUniquePeriodicDiscreteUpdate(context))
    monitor.GetInputPort("value").FixValue(context, value)
    monitor.GetInputPort("stamp").FixValue(context, stamp)
    context.SetTime(t)
    context.SetDiscreteState(monitor.EvalUniquePeriodicDiscreteUpdate(context))
    return monitor.GetOutputPort("status").Eval(context), monitor.GetOutputPort(
        "value").Eval(context)


def test_a_message_older_than_the_age_limit_is_stale_and_the_last_valid_value_is_read():
    settings = FaultHandling()
    limit = settings.max_age_periods * H
    status, _ = _monitor([0.1, 0.0], [5.0, 0.04], 0.04 + limit - 1e-6)
    assert status[0] == OK
    status, value = _monitor([0.1, 0.0], [5.0, 0.04], 0.04 + limit + 1e-6,
                             previous=[0.2, 0.0])
    assert status[0] == STALE and status[1] == pytest.approx(0.04 + limit + 1e-6)
    np.testing.assert_array_equal(value, [0.2, 0.0])


def test_nan_and_range_are_flagged_and_never_passed_on():
    status, value = _monitor([math.nan, 0.0], [1.0, 0.0], 0.0, previous=[0.2, 0.0])
    assert status[0] == NAN and np.all(np.isfinite(value))
    status, value = _monitor([0.3, 11.0], [1.0, 0.0], 0.0, previous=[0.2, 0.0])
    assert status[0] == RANGE and value[1] == 0.0


def test_a_jump_off_what_the_rate_predicts_is_flagged():
    settings = FaultHandling()
    # From 0.2 rad at rest at t = 0 to t = 0.04 at 0.5 rad/s: the trapezoid predicts 0.21.
    prediction = 0.2 + 0.5 * (0.0 + 0.5) * 0.04
    tolerance = settings.jump_rad + 0.5 * ACCELERATION_BOUND * 0.04**2
    ok, _ = _monitor([prediction + 0.99 * tolerance, 0.5], [5.0, 0.04], 0.04,
                     rate_pair=(0, 1), previous=[0.2, 0.0])
    jump, _ = _monitor([prediction + 1.01 * tolerance, 0.5], [5.0, 0.04], 0.04,
                       rate_pair=(0, 1), previous=[0.2, 0.0])
    assert ok[0] == OK and jump[0] == JUMP


def test_a_sequence_gap_is_reported_and_the_new_message_used():
    status, value = _monitor([0.3, 0.0], [1.0 + round(TS / H) + 1, 0.05], 0.05,
                             previous=[0.2, 0.0])
    assert status[0] == GAP
    np.testing.assert_array_equal(value, [0.3, 0.0])


def test_failed_solves_in_a_row_are_counted_once_each():
    record = np.zeros(RECORD_SIZE)
    record[FALLBACK] = 1.0
    counted = np.array([2.0, 0.08])
    record[0] = 0.12  # time_s is the record's first field
    assert consecutive_fallbacks(record, counted) == 3.0
    record[0] = 0.08  # counted already
    assert consecutive_fallbacks(record, counted) == 2.0
    record[0], record[FALLBACK] = 0.12, 0.0
    assert consecutive_fallbacks(record, counted) == 0.0


# --- closed loop, a few seconds of the stationary scenario ---------------------------------

def _run(faults: str, duration_s: float = 2.0, **overrides):
    scenario = load_scenario("stationary", overrides={
        "duration_s": duration_s, "nmpc.timing.deadline_ms": "inf", "faults": faults,
        **overrides})
    result = dozer_drake.simulate(scenario)
    return scenario, result, compute_metrics(result)


def _first(t, mask):
    assert np.any(mask)
    return float(t[np.argmax(mask)])


def _check_safe_bounds(scenario, result, metrics):
    """After a sensor or message fault: the edge within the valve driver's band of the
    reference, never more than 5 mm below the design, and tracking back within 1 s."""
    assert np.max(np.abs(result.world_error_m)) <= scenario.valve_driver.band_m
    assert metrics["fault_below_design_max_m"] <= 0.005
    assert metrics["fault_recovered"] is True
    assert metrics["fault_resume_s"] is not None and metrics["fault_resume_s"] <= 1.0


def test_a_sensor_dropout_coasts_then_centres_then_tracks_again():
    # A coasting bound shorter than the dropout (the default outlasts it).
    scenario, result, metrics = _run(
        "[!SensorDropout {sensor: joint, start_s: 0.5, end_s: 0.9}]",
        **{"fault_handling.coast_s": 0.2})
    t, fault = result.logs["time"], result.logs["fault"]
    handling = scenario.fault_handling
    # The last message is of t = 0.49; the first check (every Ts) that finds it older than
    # the age limit starts the coasting, and coast_s later the safe state.
    last = 0.49
    stale_at = TS * math.ceil((last + handling.max_age_periods * H) / TS + 1e-9)
    safe_at = stale_at + handling.coast_s
    # A logged sample shows the state held before that instant's updates (the check's flag
    # one log period later); the safe state is decided on the sample's time itself.
    assert _first(t, fault[:, 0] == STALE) == pytest.approx(stale_at + 0.01, abs=1e-9)
    assert _first(t, fault[:, 2] > 0) == pytest.approx(safe_at, abs=1e-9)
    safe = fault[:, 2] > 0
    assert np.all(result.logs["command"][safe, 0] == 0.0)
    # The first check after the window ends finds a fresh message.
    back = TS * math.ceil(0.9 / TS - 1e-9)
    assert not np.any(safe[t > back + 0.01 + 1e-9])
    assert metrics["fault_outcome"] == "safe state, recovered"
    assert metrics["fault_kinds"].startswith("gap(joint) stale(joint)")
    _check_safe_bounds(scenario, result, metrics)


def test_a_nan_burst_and_a_spike_are_coasted_without_reaching_the_command():
    scenario, result, metrics = _run(
        "[!SensorNan {sensor: pressures, start_s: 0.5, end_s: 0.6},"
        " !SensorSpike {sensor: joint, start_s: 1.0, end_s: 1.1, magnitude: 0.05}]")
    fault = result.logs["fault"]
    codes = set(fault[:, 0].astype(int))
    assert NAN in codes and JUMP in codes
    assert np.all(np.isfinite(result.logs["command"]))
    assert not np.any(fault[:, 2])  # both shorter than coast_s: coasted only
    assert metrics["fault_outcome"] == "coasted, recovered"
    _check_safe_bounds(scenario, result, metrics)


def test_failed_solves_fall_back_for_the_set_number_of_samples_then_centre():
    scenario, result, metrics = _run("[!SolverFailure {start_s: 0.4, end_s: 0.8}]", 1.5)
    t, fault = result.logs["time"], result.logs["fault"]
    n = scenario.fault_handling.max_fallback_samples
    # Solves at 0.40, 0.44, ... fail; the (n + 1)-th in a row is replaced by centre.
    assert _first(t, fault[:, 2] > 0) == pytest.approx(0.4 + n * TS + 0.01, abs=1e-9)
    assert not np.any(fault[t > 0.8 + 0.01 + 1e-9, 2])  # the solve at 0.8 succeeds
    records = result.solve_log
    forced = (records.array("time_s") >= 0.4 - 1e-9) & (records.array("time_s") < 0.8 - 1e-9)
    assert np.all(records.array("fallback")[forced])
    assert metrics["fault_outcome"] == "safe state, recovered"


def test_a_killed_controller_leaves_the_valve_driver_to_centre_the_spool_and_the_blade_holds():
    scenario, result, metrics = _run("[!ProcessKill {process: controller, at_s: 0.5}]", 1.2)
    t, spool = result.logs["time"], result.logs["spool"][:, 0]
    valve, driver = scenario.plant.valve, scenario.valve_driver
    xi, wn = valve.damping_ratio, valve.natural_frequency_rad_s
    last_sent = 0.48  # the command of the last sample before the kill
    response = math.log(100 / math.sqrt(1 - xi * xi)) / (xi * wn)  # 1 % settling
    centred_by = last_sent + driver.watchdog_periods * TS + driver.ramp_s + response
    after = t >= centred_by
    assert np.all(np.abs(spool[after]) < 0.01)
    from dozer_drake.model import kinematics

    edge_in_body = kinematics.edge_in_world(scenario.plant.arm, np.zeros((after.sum(), 3)),
                                            result.logs["joint_state"][after, 0])
    assert np.ptp(edge_in_body[:, 1]) < 0.005
    assert metrics["fault_outcome"] == "valve driver centred"
    assert metrics["fault_driver_centred_s"] <= last_sent + driver.watchdog_periods * TS \
        + driver.ramp_s + 0.01 + 1e-9


def test_a_killed_machine_is_reported_as_the_lost_peer_within_two_sample_times():
    # Long enough for the safe state (coast_s after the inputs went stale).
    scenario, result, metrics = _run("[!ProcessKill {process: machine, at_s: 0.5}]", 1.5)
    t, fault = result.logs["time"], result.logs["fault"]
    lost = _first(t, fault[:, 0] == PEER_LOST) - 0.01  # the logged sample after the check
    assert 0.5 < lost <= 0.5 + 2 * TS
    assert metrics["fault_outcome"] == "safe state to the end"
    assert metrics["fault_recovered"] is False


def test_a_corrupted_command_is_refused_by_the_valve_driver():
    scenario, result, metrics = _run(
        "[!MessageCorrupt {channel: valve_command, start_s: 0.5, end_s: 0.6}]", 1.2)
    assert np.all(np.abs(result.logs["driver_command"][:, 0]) <= 1.0)
    assert metrics["fault_below_design_max_m"] <= 0.005
    assert np.max(np.abs(result.world_error_m)) < 0.005


def test_without_faults_the_diagram_has_no_injector_and_reports_no_input_fault():
    scenario, result, metrics = _run("[]", 0.5)
    from dozer_drake.build.diagram import build_diagram

    names = {s.get_name() for s in build_diagram(scenario).GetSystems()}
    assert not any(name.endswith("_faults") for name in names)
    codes = set(result.logs["fault"][:, 0].astype(int))
    assert codes <= {OK, 6}  # at most an occasional failed solve (SOLVER), never an input
    assert metrics["fault_safe_s"] == 0.0


def test_sample_stamp_numbers_samples_as_the_bus_encoder_does():
    from dozer_drake.bus.codec import sample_index

    for t in (0.0, 0.01, 0.0349, 1.23):
        j = sample_stamp(t, H)
        assert j[0] == sample_index(j[1], H) and j[1] <= t < j[1] + H
