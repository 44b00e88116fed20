"""The machine and the controller over LCM (dozer_drake.bus, dozer_drake.apps): the generated
messages are what lcm-gen makes of their sources; each message survives a round trip through
LCM (memq://); the two process diagrams stepped together on memq:// give the in-process run;
and `dozer-drake run --lcm` on udpm:// runs both processes end to end."""

from __future__ import annotations

import filecmp
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import ConstantVectorSource

import dozer_drake
from dozer_drake.bus import codec
from dozer_drake.control.records import FIELD_NAMES
from dozer_drake.bus.dozer_lcm import signal_t, valve_command_t
from dozer_drake.systems.command_stamp import command_checksum, command_message

BUS = Path(dozer_drake.__file__).parent / "bus"
REPO = Path(dozer_drake.__file__).parents[1]


def _lcm_gen() -> str | None:
    beside = Path(sys.executable).with_name("lcm-gen")
    return str(beside) if beside.exists() else shutil.which("lcm-gen")


def test_the_generated_messages_are_what_lcm_gen_makes_of_their_sources(tmp_path):
    lcm_gen = _lcm_gen()
    if lcm_gen is None:
        pytest.skip("lcm-gen not installed (pip install lcm, the `lcm` extra)")
    sources = sorted((BUS / "lcmtypes").glob("*.lcm"))
    assert [s.stem for s in sources] == ["signal_t", "valve_command_t"]
    subprocess.run([lcm_gen, "-p", "--ppath", str(tmp_path), *map(str, sources)], check=True)
    generated = sorted(p.name for p in (tmp_path / "dozer_lcm").iterdir() if p.is_file())
    committed = sorted(p.name for p in (BUS / "dozer_lcm").glob("*.py"))
    assert generated == committed
    _, mismatch, errors = filecmp.cmpfiles(tmp_path / "dozer_lcm", BUS / "dozer_lcm", generated,
                                           shallow=False)
    assert mismatch == [] and errors == []


def _round_trip(lcm, channel, lcm_type, encoder, decoder, sources: dict, period_s, t_end):
    """source(s) -> encoder -> publisher ~ LCM ~ subscriber -> decoder, simulated to t_end."""
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    builder.AddSystem(encoder)
    for port, value in sources.items():
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), encoder.GetInputPort(port))
    publisher = builder.AddSystem(LcmPublisherSystem.Make(channel, lcm_type, lcm,
                                                          publish_period=period_s))
    builder.Connect(encoder.get_output_port(), publisher.get_input_port())
    subscriber = builder.AddSystem(LcmSubscriberSystem.Make(channel, lcm_type, lcm))
    builder.AddSystem(decoder)
    builder.Connect(subscriber.get_output_port(), decoder.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(t_end)
    context = decoder.GetMyContextFromRoot(simulator.get_context())
    return lambda name: decoder.GetOutputPort(name).Eval(context)


def test_a_sensor_reading_survives_the_bus_with_its_stamp():
    value = np.array([0.25, -1.5e6, math.pi])
    output = _round_trip(DrakeLcm("memq://"), "DOZER_TEST", signal_t, codec.SignalEncoder(3, 0.01),
                         codec.SignalDecoder(3), {"value": value}, 0.01, 0.0525)
    np.testing.assert_array_equal(output("value"), value)
    # The last publish was the sample at t = 0.05, the 6th of a 10 ms period from t = 0.
    np.testing.assert_allclose(output("stamp"), [6.0, 0.05], rtol=0, atol=1e-12)


def test_a_valve_command_survives_the_bus_with_its_plan_stamp_reference_and_checksum():
    sources = command_message([-0.3125, 0.25, 0.5, -1.0, 0.0625], 7.0, 0.24, [0.0125, -0.2])
    output = _round_trip(DrakeLcm("memq://"), "DOZER_TEST_COMMAND", valve_command_t,
                         codec.CommandEncoder(5), codec.CommandDecoder(5), sources, 0.04, 0.1)
    for name, value in sources.items():
        np.testing.assert_allclose(output(name), value, rtol=0, atol=1e-12)
    assert output("valve_command")[0] == -0.3125  # the plan's first, logged by the machine
    # The checksum still matches what arrives: the time crossed as integer microseconds.
    received = {name: output(name) for name in sources}
    assert received["command_checksum"][0] == command_checksum(
        received["command_plan"], received["command_reference"], *received["command_stamp"])


def test_a_message_of_the_wrong_size_reads_as_invalid_and_none_yet_as_zero():
    decoder = codec.SignalDecoder(2)
    context = decoder.CreateDefaultContext()
    message = signal_t()
    decoder.get_input_port().FixValue(context, message)
    np.testing.assert_array_equal(decoder.GetOutputPort("value").Eval(context), [0.0, 0.0])
    message.sequence, message.size, message.value = 3, 3, [1.0, 2.0, 3.0]
    decoder.get_input_port().FixValue(context, message)
    assert np.all(np.isnan(decoder.GetOutputPort("value").Eval(context)))


def _lockstep_over_memq(scenario, record=None, controller_logs: dict | None = None):
    """The two process diagrams on one memq:// LCM, stepped as the processes step: the machine
    to each sensor sample, the controller through it (every message written to the LCM log
    `record` if given, as lcm-logger would; the controller's logs into `controller_logs` if
    given)."""
    from dozer_drake.apps.controller_process import ControllerProcess
    from dozer_drake.apps.machine_process import MachineProcess

    lcm = DrakeLcm("memq://")
    if record is not None:
        lcm.SubscribeAllChannels(lambda channel, data: record.write_event(0, channel, data))
    machine, controller = MachineProcess(scenario, lcm), ControllerProcess(scenario, lcm)
    machine.initialize()
    lcm.HandleSubscriptions(0)
    assert controller.ready()
    controller.start()
    controller.step()  # the command of t = 0, which starts the machine's clock
    lcm.HandleSubscriptions(0)
    machine.start()
    steps = int(math.floor(scenario.duration_s / controller.period_s + 1e-9))
    while controller.step_index < steps:
        machine.advance_to(controller.next_time)
        lcm.HandleSubscriptions(0)
        assert controller.ready()
        controller.step()
        lcm.HandleSubscriptions(0)
    machine.advance_to(scenario.duration_s)
    if controller_logs is not None:
        from dozer_drake.bus.processes import collect_logs

        controller_logs.update(collect_logs(controller.diagram, controller.context))
    return machine.result(), machine.bus_report()


def test_faults_act_across_the_two_processes_as_in_process():
    """The same `faults:` entries injected where the signals enter each process (a NaN burst
    on the pressures in the controller process, lost commands in the machine process): the
    controller flags the same faults at the same samples, and the valve driver receives the
    same commands."""
    from dozer_drake.loading import load_scenario

    scenario = load_scenario("stationary", overrides={
        "duration_s": 0.6, "nmpc.timing.deadline_ms": math.inf,
        "faults": "[!SensorNan {sensor: pressures, start_s: 0.1, end_s: 0.2},"
                  " !MessageLoss {channel: valve_command, start_s: 0.25, end_s: 0.5,"
                  " probability: 0.5}]"})
    in_process = dozer_drake.simulate(scenario)
    controller_logs = {}
    over_bus, bus = _lockstep_over_memq(scenario, controller_logs=controller_logs)
    flagged = controller_logs["fault"]  # it steps to just after its last sample
    np.testing.assert_array_equal(flagged, in_process.logs["fault"][:len(flagged)])
    assert set(in_process.logs["fault"][:, 0].astype(int)) >= {3}  # NaN flagged
    assert bus["command_sequence_gaps"] == 0  # lost after the subscriber, not on the bus
    lost = in_process.logs["driver_command"][:, 0] != in_process.logs["command"][:, 0]
    assert np.any(lost)  # some commands lost: the driver held the previous one
    np.testing.assert_allclose(over_bus.logs["driver_command"][1:],
                               in_process.logs["driver_command"][1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(over_bus.logs["edge_position"], in_process.logs["edge_position"],
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("name, overrides, edge_tolerance_m, command_tolerance", [
    # Exact signals: the bus changes nothing (the command arrives at its sample instant).
    ("stationary", {"duration_s": 0.2, "nmpc.timing.deadline_ms": math.inf}, 1e-12, 1e-12),
    # Through the sensors and the pilot stage's dead time: the received sensor samples enter
    # the controller's continuous parts 0.1 ms after their sample instant.
    ("stationary", {"duration_s": 0.2, "sensors.enabled": True,
                    "delays.valve_dead_time_s": 0.02, "nmpc.timing.deadline_ms": math.inf},
     1e-7, 1e-4)])
def test_the_two_processes_on_memq_track_as_the_in_process_diagram(
        name, overrides, edge_tolerance_m, command_tolerance):
    """Same edge path within the integrator's differences (the bus's message events add step
    boundaries), and every command received on time with no gap."""
    from dozer_drake.loading import load_scenario

    scenario = load_scenario(name, overrides=overrides)
    in_process = dozer_drake.simulate(scenario)
    over_bus, bus = _lockstep_over_memq(scenario)
    assert over_bus.logs["time"].shape == in_process.logs["time"].shape
    np.testing.assert_allclose(over_bus.logs["edge_position"], in_process.logs["edge_position"],
                               rtol=0, atol=edge_tolerance_m)
    # The command logged at t_k is the one held before t_k's sample (t = 0: the first one).
    np.testing.assert_allclose(over_bus.logs["command"][1:], in_process.logs["command"][1:],
                               rtol=0, atol=command_tolerance)
    ts = scenario.nmpc.timing.sample_time_s
    assert bus["commands_received"] == math.ceil(scenario.duration_s / ts - 1e-9)
    assert bus["command_sequence_gaps"] == 0 and bus["command_age_ms_max"] < 1e-6


def _free_url(offset: int) -> str:
    """A multicast port of its own per test run (another run on this host uses another)."""
    return f"udpm://239.255.76.67:{7700 + (os.getpid() + offset) % 200}?ttl=0"


def _cli(*args, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "dozer_drake.apps.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def test_run_lcm_runs_both_processes_over_udpm_and_writes_the_outputs_of_run(tmp_path):
    out = tmp_path / "out"
    process = _cli("run", "plant_stationary", "--lcm", "--quiet", "--set", "duration_s=1",
                   "--out", str(out), "--lcm-url", _free_url(0))
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    for name in ("metrics.json", "timeseries.npz", "scenario.yaml", "bus_machine.json",
                 "bus_controller.json", "controller.npz"):
        assert (out / name).exists(), name
    bus = json.loads((out / "bus_machine.json").read_text())
    assert bus["commands_received"] >= 25  # 1 s at Ts = 40 ms, the t = 0 one included
    assert bus["command_sequence_gaps"] == 0
    controller = json.loads((out / "bus_controller.json").read_text())
    assert controller["status"] == "done" and controller["steps"] == 100
    metrics = json.loads((out / "metrics.json").read_text())
    in_process = dozer_drake.simulate(dozer_drake.load_scenario(
        "plant_stationary", overrides={"duration_s": 1}))
    # Commands take effect when they arrive (no pilot dead time to hide the bus in): close,
    # not equal.
    assert metrics["world_error_max_m"] == pytest.approx(
        float(np.max(np.abs(in_process.world_error_m))), abs=5e-3)


def test_a_controller_replayed_offline_on_a_log_of_the_bus_sends_the_commands_it_sent(tmp_path):
    """An LCM log of a run (lcm-logger's format), replayed into a new controller process
    (`dozer-drake controller --replay`): sample for sample the same commands."""
    lcm = pytest.importorskip("lcm", reason="the lcm package (the `lcm` extra) reads LCM logs")
    from dozer_drake.apps.controller_process import replay_controller
    from dozer_drake.loading import load_scenario

    scenario = load_scenario("stationary", overrides={"duration_s": 0.2,
                                                      "nmpc.timing.deadline_ms": math.inf})
    path = tmp_path / "run.lcmlog"
    log = lcm.EventLog(str(path), "w")
    _lockstep_over_memq(scenario, record=log)
    log.close()
    sent = {}
    for event in lcm.EventLog(str(path), "r"):
        if event.channel == "DOZER_VALVE_COMMAND":
            message = valve_command_t.decode(event.data)
            sent[message.sequence] = message.plan[0]  # the command for now
    assert sorted(sent) == list(range(1, 6))  # t = 0, 0.04, ..., 0.16
    assert replay_controller(scenario, path, tmp_path / "replay", quiet=True) == 0
    with np.load(tmp_path / "replay" / "controller.npz") as replayed:
        commands = replayed["solve_records"][:, FIELD_NAMES.index("command")]
    np.testing.assert_array_equal(commands, [sent[k] for k in sorted(sent)])
