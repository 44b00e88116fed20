"""The valve driver (systems.valve_driver.ValveDriver): its watchdog against the spool's own
second-order dynamics solved by hand, its start-up refusal, its band around the reference, and
the latest valid command kept through an invalid one; then the machine's safe state: a command
that stops coming leaves the blade held."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from dozer_drake.parameters import MachineParams, ValveDriverSettings
from dozer_drake.systems.command_stamp import MESSAGE_PORTS, command_message
from dozer_drake.systems.valve import SpoolValve
from dozer_drake.systems.valve_driver import ValveDriver

TS = 0.04
MACHINE = MachineParams()


def _driver(**settings) -> ValveDriver:
    return ValveDriver(ValveDriverSettings(**settings), MACHINE, TS)


def _fix(driver, context, command=0.5, stamp=(1.0, 0.0), reference=(math.nan, 0.0),
         theta1=0.0, pitch=0.0):
    """A one-command message (its checksum right) and the machine's own state."""
    for name, value in command_message([command], *stamp, reference).items():
        driver.GetInputPort(name).FixValue(context, value)
    driver.GetInputPort("joint_state").FixValue(context, [theta1, 0.0])
    driver.GetInputPort("body_pose").FixValue(context, [0.0, 0.0, pitch])


def _latch(driver, context):
    """The driver's update at its sample time (context's), applied."""
    context.SetDiscreteState(driver.EvalUniquePeriodicDiscreteUpdate(context))


def _spool_command(driver, context, t):
    context.SetTime(t)
    return driver.GetOutputPort("spool_command").Eval(context)[0]


def spool_after_stale_command(u0, watchdog_s, ramp_s, wn, xi, t):
    """x_v(t) of eq. (4), x'' + 2 xi wn x' + wn^2 x = wn^2 r, by hand: at rest at u0 until the
    watchdog time, then r ramps linearly to 0 over ramp_s and stays there (underdamped)."""
    sigma, wd = xi * wn, wn * math.sqrt(1 - xi * xi)
    b = -u0 / ramp_s                      # particular solution a + b tau of the ramp
    a = u0 - 2 * xi * b / wn
    c1 = u0 - a                           # x(0) = u0
    c2 = (sigma * c1 - b) / wd            # x'(0) = 0

    def ramp(tau):
        e, c, s = math.exp(-sigma * tau), math.cos(wd * tau), math.sin(wd * tau)
        x = a + b * tau + e * (c1 * c + c2 * s)
        v = b + e * ((-sigma * c1 + wd * c2) * c + (-sigma * c2 - wd * c1) * s)
        return x, v

    tau = t - watchdog_s
    if tau <= 0:
        return u0
    if tau <= ramp_s:
        return ramp(tau)[0]
    x1, v1 = ramp(ramp_s)
    s_ = tau - ramp_s
    return math.exp(-sigma * s_) * (x1 * math.cos(wd * s_)
                                    + (v1 + sigma * x1) / wd * math.sin(wd * s_))


def test_a_stale_command_ramps_the_spool_to_centre_as_its_own_dynamics_say():
    settings = ValveDriverSettings()
    u0, watchdog = 0.8, settings.watchdog_periods * TS
    builder = DiagramBuilder()
    driver = builder.AddNamedSystem("driver", ValveDriver(settings, MACHINE, TS))
    valve = builder.AddNamedSystem("valve", SpoolValve(MACHINE.valve))
    builder.Connect(driver.GetOutputPort("spool_command"), valve.GetInputPort("command"))
    for name in (*MESSAGE_PORTS, "joint_state", "body_pose"):
        builder.ExportInput(driver.GetInputPort(name), name)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    _fix(diagram, context, command=u0)  # the last command: sent at t = 0, never again
    valve.GetMyMutableContextFromRoot(context).SetContinuousState([u0, 0.0])  # at rest at u0
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    wn, xi = MACHINE.valve.natural_frequency_rad_s, MACHINE.valve.damping_ratio
    times = np.arange(0.0, 0.4, 0.002)
    simulated = []
    for t in times:
        simulator.AdvanceTo(t)
        simulated.append(valve.GetOutputPort("spool").Eval(
            valve.GetMyContextFromRoot(context))[0])
    expected = [spool_after_stale_command(u0, watchdog, settings.ramp_s, wn, xi, t)
                for t in times]
    np.testing.assert_allclose(simulated, expected, atol=1e-5)
    # Centred: inside 1 % of the stroke from then on, and so inside every path's overlap.
    tolerance = 0.01

    def centred_at(series):
        outside = np.nonzero(np.abs(series) > tolerance)[0]
        return times[outside[-1] + 1]

    assert centred_at(np.array(simulated)) == pytest.approx(centred_at(np.array(expected)),
                                                            abs=0.0021)
    # Within the watchdog time, the ramp and the spool's 1 % settling time of an
    # underdamped second-order system (envelope e^{-xi wn t} / sqrt(1 - xi^2) < 1 %).
    settling = math.log(100 / math.sqrt(1 - xi * xi)) / (xi * wn)
    assert centred_at(np.array(simulated)) <= watchdog + settings.ramp_s + settling
    assert simulated[-1] == pytest.approx(0.0, abs=1e-4)


def test_a_fresh_command_passes_unchanged_until_the_watchdog_time():
    driver = _driver(ramp_s=0.02)
    context = driver.CreateDefaultContext()
    _fix(driver, context, command=0.37, stamp=(5.0, 1.0))
    watchdog = 2.5 * TS
    assert _spool_command(driver, context, 1.0) == 0.37  # bit for bit
    assert _spool_command(driver, context, 1.0 + watchdog - 1e-9) == 0.37
    assert _spool_command(driver, context, 1.0 + watchdog + 0.01) == pytest.approx(0.37 / 2)
    assert _spool_command(driver, context, 1.0 + watchdog + 0.02) == 0.0
    assert _spool_command(driver, context, 5.0) == 0.0
    # Commands return: the driver passes them again.
    _fix(driver, context, command=0.37, stamp=(6.0, 5.0))
    assert _spool_command(driver, context, 5.01) == 0.37


def test_no_command_yet_is_centre():
    driver = _driver()
    context = driver.CreateDefaultContext()
    _fix(driver, context, command=0.5, stamp=(0.0, 0.0))  # sequence 0: the empty message
    assert _spool_command(driver, context, 0.0) == 0.0


def test_commands_are_refused_in_the_start_up_interval():
    driver = _driver(startup_s=0.25, watchdog_periods=100)
    context = driver.CreateDefaultContext()
    _fix(driver, context, command=-0.6, stamp=(1.0, 0.0))
    for t in (0.0, 0.1, 0.2499):
        assert _spool_command(driver, context, t) == 0.0
    assert _spool_command(driver, context, 0.25) == -0.6
    assert _spool_command(driver, context, 1.0) == -0.6


def test_an_invalid_command_leaves_the_latest_valid_one_in_force():
    driver = _driver()
    context = driver.CreateDefaultContext()
    _fix(driver, context, command=0.3, stamp=(1.0, 0.0))
    # The latch at the controller's sample time takes the valid command.
    _latch(driver, context)
    _fix(driver, context, command=math.nan, stamp=(2.0, 0.04))
    assert _spool_command(driver, context, 0.05) == 0.3
    _fix(driver, context, command=0.9, stamp=(3.0, math.inf))  # a garbled stamp
    assert _spool_command(driver, context, 0.05) == 0.3
    # ... and it goes stale by its own stamp.
    assert _spool_command(driver, context, 0.2) == 0.0


@pytest.mark.parametrize("pitch", [0.0, -0.06])
def test_outside_the_band_only_commands_back_towards_the_reference_pass(pitch):
    """A positive command extends the cylinders and lowers the blade (theta1 falls:
    test_architecture's machine alone). The edge, 3.41 m from joint 1, is 0.17 m from where
    theta1_ref puts it at 0.05 rad off, 0.068 m at 0.02 rad off; the band is 0.1 m."""
    driver = _driver(band_m=0.1, watchdog_periods=100)
    context = driver.CreateDefaultContext()
    reference = 0.1
    for offset, u, passes in [(+0.05, +0.4, True),    # above the band, lowering: back
                              (+0.05, -0.4, False),   # above, raising: further out
                              (-0.05, -0.4, True),    # below, raising: back
                              (-0.05, +0.4, False),   # below, lowering: further out
                              (+0.02, -0.4, True),    # inside the band: anything passes
                              (-0.02, +0.4, True)]:
        _fix(driver, context, command=u, stamp=(1.0, 0.0), reference=(reference, 0.0),
             theta1=reference + offset, pitch=pitch)
        assert _spool_command(driver, context, 0.01) == (u if passes else 0.0), (offset, u)


def test_settings_out_of_range_name_the_field():
    with pytest.raises(ValueError, match=r"ValveDriverSettings.watchdog_periods = 0.5 is "
                                         r"invalid: accepted \[1, 100\] sample times"):
        ValveDriverSettings(watchdog_periods=0.5)
    with pytest.raises(ValueError, match=r"ValveDriverSettings.band_m"):
        ValveDriverSettings(band_m=0.0)


def test_the_machine_holds_the_blade_once_its_commands_stop():
    """The machine alone, its last command (u = 0.5, lowering) sent at t = 0: the driver
    centres the spool within the watchdog time, the ramp and the spool's response, and the
    edge then moves by less than 5 mm (it is held by the closed valve)."""
    from pydrake.systems.analysis import ApplySimulatorConfig

    from dozer_drake.build.machine import build_machine, set_machine_initial_state
    from dozer_drake.loading import load_scenario

    scenario = load_scenario("stationary", overrides={"duration_s": 1.0})
    settings = scenario.valve_driver
    machine = build_machine(scenario)
    simulator = Simulator(machine)
    ApplySimulatorConfig(scenario.simulator, simulator)
    context = simulator.get_mutable_context()
    # One message: the plan 0.5 throughout (the machine's plan length, the NMPC's Nc).
    size = machine.GetInputPort("command_plan").size()
    for name, value in command_message([0.5] * size, 1, 0.0).items():
        machine.GetInputPort(name).FixValue(context, value)
    set_machine_initial_state(machine, context, scenario)
    simulator.Initialize()
    wn, xi = scenario.plant.valve.natural_frequency_rad_s, scenario.plant.valve.damping_ratio
    settling = math.log(100 / math.sqrt(1 - xi * xi)) / (xi * wn)
    centred_by = settings.watchdog_periods * TS + settings.ramp_s + settling
    simulator.AdvanceTo(settings.watchdog_periods * TS)
    assert machine.GetOutputPort("true_spool").Eval(context)[0] > 0.4  # it was moving
    simulator.AdvanceTo(centred_by)
    assert abs(machine.GetOutputPort("true_spool").Eval(context)[0]) < 0.01
    edge = machine.GetOutputPort("true_edge_position").Eval(context)[1]
    simulator.AdvanceTo(1.0)
    assert abs(machine.GetOutputPort("true_edge_position").Eval(context)[1] - edge) < 0.005
