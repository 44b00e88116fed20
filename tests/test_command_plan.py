"""The command message's plan, stamp and checksum (systems.command_stamp) and what the valve
driver (systems.valve_driver.ValveDriver) plays from it: the element for its own time against
an index computed by hand, the next element when a message is lost, the element for now when
one is late, the previous plan kept when one is garbled (its checksum fails), and the watchdog's
timing as before; then the message across LCM (memq://) with a bit flipped on the wire."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from dozer_drake.build.faults import add_command_faults
from dozer_drake.fault_settings import MessageCorrupt, MessageDelay, MessageLoss
from dozer_drake.parameters import MachineParams, ValveDriverSettings
from dozer_drake.scenario import Scenario
from dozer_drake.systems.command_stamp import (
    MESSAGE_PORTS,
    CommandStamp,
    command_checksum,
    command_message,
)
from dozer_drake.systems.valve_driver import ValveDriver, valid_command

TS = 0.04
N = 5
MACHINE = MachineParams()
SETTINGS = ValveDriverSettings()
WATCHDOG_S = SETTINGS.watchdog_periods * TS  # 0.1 s


def planned(k: int, j: int) -> float:
    """Element j of the plan sent at sample k (t_k = k Ts): distinct values inside [-1, 1], so
    that which element of which plan the driver plays can be read off its output."""
    return (k % 9) / 10 + j / 100


def _driver(**settings) -> ValveDriver:
    return ValveDriver(ValveDriverSettings(**settings), MACHINE, TS, N)


def _link(faults: list, t_end: float = 1.0):
    """A controller's messages (plan k from t_k = k Ts, `planned`, through a zero-order hold as
    the NMPC holds its plan, stamped and checksummed by CommandStamp) into a valve driver,
    through the scenario's command faults (`add_command_faults`, as in the diagram). Returns
    the driver's spool command at t (simulated to t)."""
    scenario = Scenario(faults=faults)
    assert scenario.nmpc.problem.control_horizon == N and scenario.nmpc.timing.sample_time_s == TS
    times = TS * np.arange(int(round(t_end / TS)) + 1)
    plans = np.array([[planned(k, j) for j in range(N)] for k in range(times.size)]).T
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, plans)))
    hold = builder.AddSystem(ZeroOrderHold(TS, N))
    builder.Connect(source.get_output_port(), hold.get_input_port())
    stamp = builder.AddSystem(CommandStamp(TS, N))
    builder.Connect(hold.get_output_port(), stamp.GetInputPort("planned"))
    for name, value in (("fault", np.zeros(4)), ("reference", [math.nan, 0.0])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        stamp.GetInputPort(name))
    received = add_command_faults(builder, scenario,
                                  *(stamp.GetOutputPort(name) for name in MESSAGE_PORTS))
    driver = builder.AddSystem(ValveDriver(SETTINGS, MACHINE, TS, N))
    for name, port in zip(MESSAGE_PORTS, received, strict=True):
        builder.Connect(port, driver.GetInputPort(name))
    for name, value in (("joint_state", [0.0, 0.0]), ("body_pose", [0.0, 0.0, 0.0])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        driver.GetInputPort(name))
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    driver_context = driver.GetMyContextFromRoot(context)

    def spool_command(t: float) -> float:
        simulator.AdvanceTo(t)
        return driver.GetOutputPort("spool_command").Eval(driver_context)[0]

    return spool_command


def _fix(driver, context, plan, sequence, sent_s, reference=(math.nan, 0.0)):
    for name, value in command_message(plan, sequence, sent_s, reference).items():
        driver.GetInputPort(name).FixValue(context, value)
    driver.GetInputPort("joint_state").FixValue(context, [0.0, 0.0])
    driver.GetInputPort("body_pose").FixValue(context, [0.0, 0.0, 0.0])


def _latch_at(driver, context, t):
    """The driver's update at its sample time t, applied."""
    context.SetTime(t)
    context.SetDiscreteState(driver.EvalUniquePeriodicDiscreteUpdate(context))


def _output(driver, context, t):
    context.SetTime(t)
    return driver.GetOutputPort("spool_command").Eval(context)[0]


# (stamp (s), t (s), the element floor((t - stamp) / Ts), by hand; past the plan: its last)
PLAYED = [(0.08, 0.09, 0), (0.08, 0.119, 0), (0.08, 0.121, 1), (0.08, 0.205, 3),
          (0.08, 0.33, 4), (0.08, 0.55, 4), (0.2, 0.2001, 0), (0.2, 0.3, 2)]


@pytest.mark.parametrize(("sent_s", "t", "element"), PLAYED)
def test_the_driver_plays_the_element_of_the_plan_for_its_own_time(sent_s, t, element):
    """One message, never followed by another (the watchdog off: 100 Ts): the plan's elements
    one sample time after another from its stamp, its last held past its end."""
    plan = [0.1, -0.2, 0.3, -0.4, 0.5]
    driver = _driver(watchdog_periods=100)
    simulator = Simulator(driver)
    context = simulator.get_mutable_context()
    _fix(driver, context, plan, 3, sent_s)
    simulator.AdvanceTo(t)  # the driver's updates at 0, Ts, ... <= t
    assert driver.GetOutputPort("spool_command").Eval(context)[0] == plan[element]


def test_without_faults_the_driver_plays_each_plan_s_first_element_bit_for_bit():
    spool_command = _link([])
    for k in (1, 5, 12):
        for t in (k * TS + 1e-6, k * TS + 0.5 * TS, (k + 1) * TS - 1e-6):
            assert spool_command(t) == planned(k, 0), t


def test_a_lost_message_plays_the_next_element_of_the_plan_held():
    """Messages of t = 0.2 and 0.24 lost: the plan of 0.16 goes on (elements 1, 2), until its
    watchdog time (0.16 + 2.5 Ts = 0.26) ramps it; the message of 0.28 is played again."""
    spool_command = _link([MessageLoss(channel="valve_command", start_s=0.2, end_s=0.28,
                                       probability=1.0)])
    assert spool_command(0.19) == planned(4, 0)
    assert spool_command(0.21) == planned(4, 1)
    assert spool_command(0.25) == planned(4, 2)
    # The ramp: 1 - (age - watchdog) / ramp_s at age 0.11 s.
    assert spool_command(0.27) == pytest.approx(planned(4, 2) * (1 - 0.01 / SETTINGS.ramp_s))
    assert spool_command(0.29) == planned(7, 0)


def test_a_late_message_is_played_at_the_element_for_now():
    """A burst of delay of 3 Ts (0.12 s, longer than the 2.5 Ts watchdog): the older messages
    that arrive first are not played (the plan of 0.16 is newer: it goes on), then each late
    message plays its element 3, the one for now; messages keep arriving, so the watchdog does
    not centre. After the burst, each message's first element again."""
    spool_command = _link([MessageDelay(channel="valve_command", start_s=0.2, end_s=0.4,
                                        delay_s=0.12)])
    assert spool_command(0.21) == planned(4, 1)
    assert spool_command(0.25) == planned(4, 2)
    assert spool_command(0.29) == planned(4, 3)  # the message of 0.16, 3 Ts late
    assert spool_command(0.33) == planned(5, 3)
    assert spool_command(0.37) == planned(6, 3)
    assert spool_command(0.41) == planned(10, 0)


def test_a_garbled_message_fails_its_checksum_and_the_previous_plan_is_kept():
    """The message of t = 0.2 has its element 1 garbled to a value inside [-1, 1] (no range
    check can see it); its element 0, intact, is not played either: the message is refused."""
    spool_command = _link([MessageCorrupt(channel="valve_command", start_s=0.2, end_s=0.24,
                                          index=1, value=0.5)])
    assert spool_command(0.21) == planned(4, 1)
    assert spool_command(0.25) == planned(6, 0)


def test_a_checksum_catches_any_changed_value_of_the_message():
    plan, reference = [0.25, -0.5, 0.125], [0.01, -0.2]
    good = command_message(plan, 9, 0.32, reference)
    checksum = good["command_checksum"][0]
    assert valid_command(plan, [9.0, 0.32], reference, checksum)
    # CRC-32 of the bytes the docstring names, by hand.
    payload = (np.array([9, 320000], "<i8").tobytes() + np.array(reference, "<f8").tobytes()
               + np.array(plan, "<f8").tobytes())
    assert checksum == zlib.crc32(payload)
    assert not valid_command([0.25, -0.5, 0.126], [9.0, 0.32], reference, checksum)
    assert not valid_command(plan, [10.0, 0.32], reference, checksum)
    assert not valid_command(plan, [9.0, 0.36], reference, checksum)
    assert not valid_command(plan, [9.0, 0.32], [0.02, -0.2], checksum)
    assert math.isnan(command_checksum(plan, reference, math.nan, 0.32))
    # A sign bit flipped on a zero: equal as numbers, not as bytes.
    assert command_checksum([0.0], reference, 9, 0.32) != command_checksum([-0.0], reference,
                                                                           9, 0.32)


def test_the_watchdog_centres_a_plan_as_it_centred_a_command():
    """The last message at t = 0 (a plan of five): its elements play for 2.5 Ts after it
    arrived, then the ramp to centre as a single command's (the one-command driver's timing:
    tests/test_valve_driver.py), not after the plan's end."""
    plan = [0.1, -0.2, 0.3, -0.4, 0.5]
    driver = _driver()
    simulator = Simulator(driver)
    context = simulator.get_mutable_context()
    _fix(driver, context, plan, 1, 0.0)
    for t, expected in [(0.01, plan[0]), (0.05, plan[1]), (0.09, plan[2]),
                        (WATCHDOG_S - 1e-9, plan[2]),
                        (WATCHDOG_S + 0.5 * SETTINGS.ramp_s, 0.5 * plan[2]),
                        (WATCHDOG_S + SETTINGS.ramp_s, 0.0), (0.15, 0.0), (0.3, 0.0)]:
        simulator.AdvanceTo(t)
        assert driver.GetOutputPort("spool_command").Eval(context)[0] == pytest.approx(
            expected, abs=1e-12), t


def test_a_message_older_than_its_plan_is_centred_though_messages_arrive():
    """Messages keep arriving (the watchdog of arrivals is fresh) but one sent 8 Ts ago: its
    element for now is past the plan's end, its last element began 3 Ts ago (> 2.5 Ts)."""
    plan = [0.1, -0.2, 0.3, -0.4, 0.5]
    driver = _driver()
    context = driver.CreateDefaultContext()
    _fix(driver, context, plan, 1, 0.0)
    _latch_at(driver, context, 0.0)
    _latch_at(driver, context, 0.24)   # the message of 0 seen again: no new arrival since 0
    _fix(driver, context, [0.7] * N, 2, 0.04)
    _latch_at(driver, context, 0.28)   # a newer one, 6 Ts late: arrived after 0.24
    assert _output(driver, context, 0.29) == 0.7  # element 4 (6 -> the last), began 0.2
    _fix(driver, context, [0.9] * N, 3, 0.0)  # 8 Ts late (and a newer sequence)
    _latch_at(driver, context, 0.32)
    assert _output(driver, context, 0.33) == 0.0  # element 4 began at 0.16: 0.17 s ago


def test_in_the_safe_state_the_plan_is_centre_and_its_checksum_that_of_centre():
    system = CommandStamp(TS, 3)
    context = system.CreateDefaultContext()
    system.GetInputPort("planned").FixValue(context, [0.4, 0.5, 0.6])
    system.GetInputPort("reference").FixValue(context, [0.01, -0.2])
    system.GetInputPort("fault").FixValue(context, [0.0, -1.0, 0.0, 0.0])
    context.SetTime(0.12)
    context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context))  # sample 1
    plan, checksum = system.GetOutputPort("command_plan"), system.GetOutputPort(
        "command_checksum")
    np.testing.assert_array_equal(plan.Eval(context), [0.4, 0.5, 0.6])
    np.testing.assert_array_equal(system.GetOutputPort("command_stamp").Eval(context),
                                  [1.0, 0.12])
    assert checksum.Eval(context)[0] == command_checksum([0.4, 0.5, 0.6], [0.01, -0.2], 1,
                                                         0.12)
    system.GetInputPort("fault").FixValue(context, [2.0, 0.0, 1.0, 0.0])  # the safe state
    np.testing.assert_array_equal(plan.Eval(context), [0.0, 0.0, 0.0])
    assert checksum.Eval(context)[0] == command_checksum([0.0] * 3, [0.01, -0.2], 1, 0.12)


def test_a_bit_flipped_on_the_wire_is_refused_by_the_driver():
    """A valve_command_t encoded, one bit of its plan's bytes flipped, decoded (the LCM type
    still parses): the decoder's ports fail the checksum."""
    from dozer_drake.bus import codec
    from dozer_drake.bus.dozer_lcm import valve_command_t

    message = valve_command_t()
    sent = command_message([0.25, -0.5, 0.125, 0.0, 1.0], 12, 0.44, [0.01, -0.2])
    message.utime, message.sequence = codec.to_utime(0.44), 12
    message.plan, message.size = sent["command_plan"], N
    message.reference, message.checksum = sent["command_reference"], int(
        sent["command_checksum"][0])
    data = bytearray(message.encode())
    decoder = codec.CommandDecoder(N)
    context = decoder.CreateDefaultContext()

    def received():
        decoder.get_input_port().FixValue(context, valve_command_t.decode(bytes(data)))
        ports = [decoder.GetOutputPort(name).Eval(context) for name in MESSAGE_PORTS]
        return valid_command(ports[0].tolist(), ports[1].tolist(), ports[2], ports[3][0])

    assert received()
    # The plan's doubles follow the fingerprint (8), utime, sequence (8 each) and size (4):
    # the low bit of the first element's last mantissa byte (big-endian on LCM's wire).
    data[8 + 8 + 8 + 4 + 7] ^= 0x01
    assert valve_command_t.decode(bytes(data)).plan[0] != 0.25
    assert not received()


def test_with_the_watchdog_from_the_plan_a_stopped_controller_s_plan_plays_to_its_end():
    """watchdog_from "plan": the last message at t = 0 plays all five elements, its last
    (begun at 4 Ts) for 2.5 Ts, then the ramp: centre (4 + 2.5) Ts + ramp_s after it."""
    plan = [0.1, -0.2, 0.3, -0.4, 0.5]
    driver = _driver(watchdog_from="plan")
    simulator = Simulator(driver)
    context = simulator.get_mutable_context()
    _fix(driver, context, plan, 1, 0.0)
    end = 4 * TS + WATCHDOG_S
    for t, expected in [(0.01, plan[0]), (0.13, plan[3]), (0.17, plan[4]),
                        (end - 1e-9, plan[4]), (end + 0.5 * SETTINGS.ramp_s, 0.5 * plan[4]),
                        (end + SETTINGS.ramp_s, 0.0)]:
        simulator.AdvanceTo(t)
        assert driver.GetOutputPort("spool_command").Eval(context)[0] == pytest.approx(
            expected, abs=1e-12), t
    with pytest.raises(ValueError, match=r"ValveDriverSettings.watchdog_from = 'stamp' is "
                                         r"invalid: accepted 'arrival' or 'plan'"):
        ValveDriverSettings(watchdog_from="stamp")


def test_the_driver_reports_the_element_it_plays_and_the_outcome_names_it():
    from dozer_drake.analysis.faults import fault_metrics

    plan = [0.1, -0.2, 0.3, -0.4, 0.5]
    driver = _driver()
    simulator = Simulator(driver)
    context = simulator.get_mutable_context()
    _fix(driver, context, plan, 1, 0.0)
    elements = []
    for t in (0.01, 0.05, 0.09):
        simulator.AdvanceTo(t)
        elements.append(driver.GetOutputPort("plan_element").Eval(context)[0])
    assert elements == [0.0, 1.0, 2.0]
    fresh = driver.CreateDefaultContext()
    _fix(driver, fresh, plan, 0, 0.0)  # sequence 0: no message yet
    assert driver.GetOutputPort("plan_element").Eval(fresh)[0] == -1.0
    # A run whose driver played element 1 at t = 0.5 and never centred.
    t = np.arange(0.0, 1.0, 0.01)
    element = np.where(np.isclose(t, 0.5), 1.0, 0.0)
    command = np.full_like(t, 0.2)
    metrics = fault_metrics(t, np.zeros((t.size, 4)), np.zeros_like(t), command, command,
                            ["joint"], element)
    assert metrics["fault_driver_plan_s"] == 0.5
    assert metrics["fault_outcome"] == "valve driver played its plan"
    assert fault_metrics(t, np.zeros((t.size, 4)), np.zeros_like(t), command, command,
                         ["joint"], np.zeros_like(t))["fault_outcome"] == "not flagged"


def test_the_driver_checks_each_message_once_and_by_its_values(monkeypatch):
    """The message's check (the CRC) runs once per message, not on every evaluation of the
    driver's output (the memo is by value); a message changed in place under the same stamp is
    checked again and refused."""
    import dozer_drake.systems.valve_driver as valve_driver

    checks = []
    real = valve_driver.plan_checksum
    monkeypatch.setattr(valve_driver, "plan_checksum",
                        lambda plan, header: checks.append(1) or real(plan, header))
    plan = [0.1, -0.2, 0.3, -0.4, 0.5]
    driver = _driver(watchdog_periods=100)
    context = driver.CreateDefaultContext()
    _fix(driver, context, plan, 3, 0.08)
    _latch_at(driver, context, 0.08)
    for t in np.linspace(0.081, 0.119, 40):
        assert _output(driver, context, t) == plan[0]
    assert len(checks) <= 2  # the latch's read and the outputs': one message
    # Garbled in place: same stamp and checksum, one value changed.
    driver.GetInputPort("command_plan").FixValue(context, [0.9, -0.2, 0.3, -0.4, 0.5])
    assert _output(driver, context, 0.1) == plan[0]  # refused: the held plan plays
    assert len(checks) >= 2
