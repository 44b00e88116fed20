"""DelayCompensator: the window's valve-input segments by hand, and its prediction against the
prediction model's own f_d."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from dozer_drake.model.prediction import ModelSmoothing, PredictionModel, model_state
from dozer_drake.parameters import MachineParams
from dozer_drake.systems.delay_compensator import DelayCompensator, valve_input_segments

TS = 0.04


@pytest.fixture(scope="module")
def model():
    return PredictionModel(MachineParams(), TS, 6, ModelSmoothing())


def test_segments_by_hand():
    # t = 0.4, age 20 ms, dead time 20 ms: [0.38, 0.42], the valve sees u_{k-1} (sent at 0.36)
    # from 0.38 on, the whole window.
    segments = valve_input_segments(0.4, 0.02, 0.02, TS)
    assert [j for _, j in segments] == [1]
    np.testing.assert_allclose([d for d, _ in segments], [0.04])
    # age 30 ms, dead time 30 ms: [0.37, 0.43]; u_{k-2} until 0.39 (sent at 0.32 + 0.03 is
    # 0.35..0.39), u_{k-1} from 0.39.
    segments = valve_input_segments(0.4, 0.03, 0.03, TS)
    assert [j for _, j in segments] == [2, 1]
    np.testing.assert_allclose([d for d, _ in segments], [0.02, 0.04])
    # No dead time: [0.35, 0.4]: u_{k-2} on [0.35, 0.36), u_{k-1} on [0.36, 0.4).
    segments = valve_input_segments(0.4, 0.05, 0.0, TS)
    assert [j for _, j in segments] == [2, 1]
    np.testing.assert_allclose([d for d, _ in segments], [0.01, 0.04])
    assert valve_input_segments(0.4, 0.0, 0.0, TS) == []


def _context(compensator, time_s, measured, command, history):
    context = compensator.CreateDefaultContext()
    context.SetTime(time_s)
    compensator.GetInputPort("measured_state").FixValue(context, measured)
    compensator.GetInputPort("command").FixValue(context, [command])
    context.SetDiscreteState(np.asarray(history, dtype=float))
    return context


MEASURED = np.array([0.05, 0.01, 6.0e6, 9.0e6, 0.2, 0.5])


def test_no_delay_passes_the_measurement_through(model):
    compensator = DelayCompensator(model, TS, 0.0, 0.0)
    context = _context(compensator, 0.4, MEASURED, 0.3, [0.1])
    np.testing.assert_array_equal(compensator.GetOutputPort("state").Eval(context), MEASURED)


def test_one_sample_window_is_the_models_f_d(model):
    """age + dead time = Ts under one command: exactly the model's step (same substeps)."""
    compensator = DelayCompensator(model, TS, 0.02, 0.02)
    context = _context(compensator, 0.4, MEASURED, 0.3, [-0.7, -0.7])
    expected = model.step(model_state(*MEASURED), 0.3)
    expected[2:4] *= 1e6
    np.testing.assert_allclose(compensator.GetOutputPort("state").Eval(context), expected,
                               rtol=1e-12)


def test_two_commands_are_applied_in_order(model):
    """age 30 ms, dead time 30 ms: u_{k-2} for 20 ms, then u_{k-1} for 40 ms, against the
    model's own RK4 pieces (u_{k-2} is the history's first entry)."""
    compensator = DelayCompensator(model, TS, 0.03, 0.03)
    context = _context(compensator, 0.4, MEASURED, 0.3, [-0.5, 0.9, 0.9])
    short = PredictionModel(MachineParams(), 0.02, 3, ModelSmoothing())
    expected = model.step(short.step(model_state(*MEASURED), -0.5), 0.3)
    expected[2:4] *= 1e6
    np.testing.assert_allclose(compensator.GetOutputPort("state").Eval(context), expected,
                               rtol=1e-12)


def test_history_update_pushes_the_held_command(model):
    compensator = DelayCompensator(model, TS, 0.03, 0.03)
    context = _context(compensator, 0.39, MEASURED, 0.3, [-0.5, 0.9, 0.1])
    simulator = Simulator(compensator, context)
    simulator.AdvanceTo(0.41)  # one update, at 0.4
    np.testing.assert_array_equal(context.get_discrete_state_vector().value(), [0.3, -0.5, 0.9])


# The window of age 30 ms and dead time 30 ms at t = 0.4 (test_segments_by_hand): u_{k-2} (the
# history's first entry) for 20 ms, then u_{k-1} (the command input) for 40 ms.
WINDOW = (0.03, 0.03)


def _window_by_hand(model, u_before, u_last, tau_ext=0.0, pitch=0.0):
    """That window's prediction by the model's own advance, pressures back in Pa."""
    x = model.advance(model_state(*MEASURED), u_before, 0.02, tau_ext, pitch)
    x = model.advance(x, u_last, 0.04, tau_ext, pitch)
    x[2:4] *= 1e6
    return x


@pytest.mark.parametrize("tau_ext, pitch", [(2.0e4, 0.0), (0.0, 0.1), (-1.5e4, -0.08)])
def test_tau_ext_and_body_pitch_enter_the_prediction_as_in_the_model(model, tau_ext, pitch):
    compensator = DelayCompensator(model, TS, *WINDOW)
    context = _context(compensator, 0.4, MEASURED, 0.3, [-0.5, 0.9, 0.9])
    compensator.GetInputPort("tau_ext").FixValue(context, [tau_ext])
    compensator.GetInputPort("body_pitch").FixValue(context, [pitch])
    predicted = compensator.GetOutputPort("state").Eval(context)
    np.testing.assert_allclose(predicted, _window_by_hand(model, -0.5, 0.3, tau_ext, pitch),
                               rtol=1e-12)
    # Each input moves the prediction far beyond that tolerance (the oil spring takes the
    # torque: the chamber pressures change by 2.6 kPa for the 0.1 rad pitch's 0.9 kN m of
    # gravity torque, by 60 kPa for the 20 kN m), so ignoring one fails the comparison above.
    without = _window_by_hand(model, -0.5, 0.3)
    assert np.max(np.abs(predicted - without) / np.abs(without)) > 1e-3


def test_unconnected_tau_ext_and_body_pitch_act_as_zero(model):
    compensator = DelayCompensator(model, TS, *WINDOW)
    unconnected = _context(compensator, 0.4, MEASURED, 0.3, [-0.5, 0.9, 0.9])
    zeros = _context(compensator, 0.4, MEASURED, 0.3, [-0.5, 0.9, 0.9])
    compensator.GetInputPort("tau_ext").FixValue(zeros, [0.0])
    compensator.GetInputPort("body_pitch").FixValue(zeros, [0.0])
    state = compensator.GetOutputPort("state")
    np.testing.assert_array_equal(state.Eval(unconnected), state.Eval(zeros))
    np.testing.assert_allclose(state.Eval(unconnected), _window_by_hand(model, -0.5, 0.3),
                               rtol=1e-12)


def test_commands_outside_the_valve_range_are_clipped_as_the_valve_clips_them(model):
    """The SpoolValve saturates its command to [-1, 1]; the model's spool (eq. 4) does not, so
    the compensator clips the commands it replays: 1.7 acts as 1, -2.5 as -1."""
    compensator = DelayCompensator(model, TS, *WINDOW)
    context = _context(compensator, 0.4, MEASURED, 1.7, [-2.5, 0.9, 0.9])
    predicted = compensator.GetOutputPort("state").Eval(context)
    np.testing.assert_allclose(predicted, _window_by_hand(model, -1.0, 1.0), rtol=1e-12)
    # Unclipped, the spool would be driven 70 % further: a different prediction.
    unclipped = _window_by_hand(model, -2.5, 1.7)
    assert abs(unclipped[4] - predicted[4]) > 0.05


@pytest.mark.parametrize("sample_time_s", [0.01, 0.04, 0.1])
def test_the_history_keeps_every_command_the_window_needs(model, sample_time_s):
    """For every age and dead time the scenario accepts (bus delay up to 0.1 s, plus one
    sensor period; dead time below Ts), the oldest command the window replays (j) is one the
    compensator keeps (the command input and its discrete state): the fallback to the oldest
    kept command is never taken in a diagram."""
    for age in np.arange(0.0, 0.111, 0.005):
        for dead_time in np.arange(0.0, sample_time_s, sample_time_s / 8):
            compensator = DelayCompensator(model, sample_time_s, age, dead_time)
            kept = 1 + compensator.CreateDefaultContext().get_discrete_state_vector().size()
            segments = valve_input_segments(0.4, age, dead_time, sample_time_s)
            assert max((j for _, j in segments), default=0) <= kept, (age, dead_time)


def test_a_window_longer_than_the_history_holds_the_oldest_kept_command(model):
    """The fallback itself, reached only by widening a built compensator's window (its
    history is sized for the window it was built with; see the test above): age 0.1 s, dead
    time 30 ms, on a history of 2 (built for age 0). The window [0.3, 0.43] splits at 0.39,
    0.35 and 0.31: j = 4 (10 ms), 3, 2, 1 (40 ms each); j = 4 is older than the oldest kept
    command (j = 3, the history's last entry), which is then held back to the window's start."""
    compensator = DelayCompensator(model, TS, 0.0, 0.03)
    compensator._age = 0.1
    context = _context(compensator, 0.4, MEASURED, 0.3, [-0.5, 0.8])
    expected = model_state(*MEASURED)
    for u, duration in ((0.8, 0.01), (0.8, 0.04), (-0.5, 0.04), (0.3, 0.04)):
        expected = model.advance(expected, u, duration)
    expected[2:4] *= 1e6
    np.testing.assert_allclose(compensator.GetOutputPort("state").Eval(context), expected,
                               rtol=1e-12)
