"""The two processes in real time: a late controller skips the sensor samples it is too late
for rather than queueing (on memq://, with a fake clock for the arrivals and the steps' durations), its
commands keep their own samples' stamps, and what the runs measure of the bus (`bus.timing`)
is summarised as defined: rates, one-way latencies, commands after the pilot stage's latch,
the real-time rate the machine reached."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm

from dozer_drake.apps.controller_process import (
    CONTROLLER_REPORT,
    ControllerProcess,
    first_sample_in_time,
    write_controller_outputs,
)
from dozer_drake.bus import timing
from dozer_drake.bus.channels import COMMAND_CHANNEL
from dozer_drake.bus.codec import from_utime, to_utime
from dozer_drake.bus.dozer_lcm import signal_t, valve_command_t
from dozer_drake.loading import load_scenario

PERIOD_MS, SAMPLES = 10, 14
"""The sensors' period (plant_stationary: 10 ms) and the samples each fake run offers."""


def _run_on_a_fake_clock(step_ms, tmp_path, dead_time_s=0.0, lost=()):
    """A controller process (the test law, on memq://) fed sample j at j * PERIOD_MS of a fake
    clock; step k costs step_ms(k) of it. dead_time_s is the pilot stage's dead time its skip
    rule counts with (the test law's scenarios have none: set on the process, the only
    place the rule reads it). The samples in `lost` never arrive. Before each step the samples arrived by then are
    published, and an idle controller waits (the clock moves on) for the next one. Returns the
    process, the samples it stepped through and the stamps (ms) of the commands it sent."""
    scenario = load_scenario("plant_stationary", overrides={"duration_s": 0.2})
    assert round(1e3 * scenario.sensors.sample_period_s) == PERIOD_MS
    lcm = DrakeLcm("memq://")
    process = ControllerProcess(scenario, lcm)
    process.dead_time_s = dead_time_s
    commands = []
    lcm.Subscribe(COMMAND_CHANNEL, lambda data: commands.append(
        round(1e3 * from_utime(valve_command_t.decode(data).utime))))
    published = 0

    def arrive_until(now_ms):
        nonlocal published
        while published < SAMPLES and published * PERIOD_MS <= now_ms:
            for channel in process.channels if published not in lost else ():
                message = signal_t()
                message.utime = to_utime(1e-3 * published * PERIOD_MS)
                message.sequence, message.value, message.size = published + 1, [0.1, 0.0], 2
                lcm.Publish(channel, message.encode())
            published += 1
        lcm.HandleSubscriptions(0)

    now, stepped, k = 0, [], 0
    arrive_until(now)
    process.start()
    while True:
        if not process.ready():
            if published == SAMPLES:
                break
            now = published * PERIOD_MS  # idle until the next sample arrives
            arrive_until(now)
            continue
        process.step()
        stepped.append(process.step_index - 1)
        now += step_ms(k)
        k += 1
        arrive_until(now)
    lcm.HandleSubscriptions(0)
    if tmp_path is not None:
        write_controller_outputs(process, tmp_path, "done")
    return process, stepped, commands


def test_the_oldest_sample_still_in_time_is_the_first_whose_latch_is_ahead():
    # Samples every 10 ms, the machine at sample 20 (t = 0.2 s).
    assert first_sample_in_time(20, 0.0, 0.01) == 20  # no dead time: the newest
    assert first_sample_in_time(20, 0.03, 0.01) == 18  # latch at 0.21 s; 17's at 0.20 passed
    assert first_sample_in_time(20, 0.025, 0.01) == 18  # 18's latch at 0.205, 17's at 0.195
    assert first_sample_in_time(20, 0.005, 0.01) == 20


@pytest.mark.parametrize("step_ms, dead_time_s, skipped", [
    # Each step 15 ms against a sample every 10: at 30 ms samples 2 and 3 are in, so 2 is
    # skipped; at 60 ms 5 (6 in), at 90 ms 8: every third sample from 2 on.
    (lambda k: 15, 0.0, [2, 5, 8, 11]),
    # The same with a 30 ms dead time: a sample is in time while the machine is less than 3
    # samples on. At 90 ms (step 6, the 7th) samples up to 9 are in: 6's latch (90 ms) has
    # passed, 7 is stepped; at 120 ms up to 12: 9 skipped, 10 stepped.
    (lambda k: 15, 0.03, [6, 9]),
    # A long step (sample 1's, 35 ms: a slow solve) ending at 45 ms, when samples 2-4 are in:
    # 2 and 3 skipped; fast steps after it keep up (they wait for each sample).
    (lambda k: 35 if k == 1 else 5, 0.0, [2, 3]),
    # ... with a 30 ms dead time: at 45 ms, 2's latch (50 ms) is ahead: nothing skipped.
    (lambda k: 35 if k == 1 else 5, 0.03, []),
    # Fast steps: never late, every sample in turn.
    (lambda k: 4, 0.0, [])])
def test_a_late_controller_skips_the_samples_it_is_too_late_for_and_keeps_its_stamps(
        step_ms, dead_time_s, skipped, tmp_path):
    process, stepped, commands = _run_on_a_fake_clock(step_ms, tmp_path, dead_time_s)
    assert process.skipped == skipped
    assert stepped == [j for j in range(SAMPLES) if j not in skipped]
    # A command per sample time Ts = 40 ms that was stepped through, stamped with that sample;
    # a skipped one's is never sent (the driver ages the one before on the machine's clock).
    ts_ms = round(1e3 * process.scenario.nmpc.timing.sample_time_s)
    assert commands == [j * PERIOD_MS for j in stepped if (j * PERIOD_MS) % ts_ms == 0]
    report = json.loads((tmp_path / CONTROLLER_REPORT).read_text())
    assert report["samples_skipped"] == len(skipped)
    with np.load(tmp_path / timing.CONTROLLER_TIMING) as saved:
        np.testing.assert_array_equal(saved["skipped"], skipped)
        np.testing.assert_array_equal(saved["step_walls"][:, 0], stepped)


def test_a_sample_whose_message_was_lost_is_skipped_when_the_next_one_comes():
    process, stepped, _ = _run_on_a_fake_clock(lambda k: 4, tmp_path=None, lost=(5,))
    assert process.skipped == [5]
    assert stepped == [j for j in range(SAMPLES) if j != 5]


def test_the_bus_summary_joins_the_two_processes_timings(tmp_path):
    """Hand-made timings: two sensor samples and two commands, each latency chosen."""
    period_s = 0.01
    # The machine published samples 0 (t = 0) and 4 (t = 0.04) at walls 100.000 and 100.040
    # (the advances that did it ended 0.5 ms later; before it, one to 1 us short of 0.04);
    # the commands of those samples arrived at machine times 0.0 (before its clock ran: not
    # counted) and 0.065 (age 25 ms), at walls 100.003 and 100.070.
    np.savez(tmp_path / timing.MACHINE_TIMING,
             sample_walls=[[0, 100.000, 100.0005], [39_999, 100.030, 100.039],
                           [40_000, 100.040, 100.0405]],
             commands=[[0.0, 1, 0.0, 100.003], [0.065, 2, 0.04, 100.070]])
    # The controller got them at 100.001 (twice: the t = 0 sample repeated) and 100.0425, and
    # published the commands at 100.002 and 100.060.
    np.savez(tmp_path / timing.CONTROLLER_TIMING, period_s=period_s, skipped=[1, 2, 3],
             step_walls=[[0, 100.0005, 100.0021], [4, 100.043, 100.0601]],
             command_walls=[[0, 100.002], [40_000, 100.060]],
             **{f"{timing.ARRIVAL_PREFIX}DOZER_JOINT": [[0, 100.001], [0, 100.001],
                                                          [40_000, 100.0425]]})
    summary = timing.bus_summary(tmp_path, dead_time_s=0.02)
    joint = summary["channels"]["DOZER_JOINT"]
    assert joint["messages"] == 3
    assert joint["one_way"]["count"] == 1  # the t = 0 sample arrived before the clock ran
    assert joint["one_way"]["median_ms"] == pytest.approx(2.5)
    command = summary["channels"][COMMAND_CHANNEL]
    assert command["one_way"]["count"] == 1
    assert command["one_way"]["median_ms"] == pytest.approx(10.0)  # 100.070 - 100.060
    assert summary["loop_latency_wall"]["median_ms"] == pytest.approx(30.0)  # - 100.040
    assert summary["command_age_machine"]["max_ms"] == pytest.approx(25.0)
    assert summary["commands_after_latch"] == 1  # 25 ms >= the 20 ms dead time
    assert summary["samples_skipped"] == 3 and summary["steps"] == 2
    assert summary["publish_advance_wall"]["max_ms"] == pytest.approx(0.5)


def test_a_command_is_after_the_latch_from_an_age_of_the_dead_time_or_any_age_without_one():
    ages_ms = [0.0, 10.0, 29.99, 30.0, 45.0]
    assert timing.commands_after_latch(ages_ms, dead_time_s=0.03) == 2  # 30 and 45
    assert timing.commands_after_latch(ages_ms, dead_time_s=0.0) == 4  # all but the on-time


def test_the_realtime_summary_reports_the_rate_reached_and_the_slowest_second():
    # 2 s simulated: the first second in 2 s of wall time (0.5x), the second in 1 s (1x).
    sim = np.linspace(0.0, 2.0, 201)
    wall = np.where(sim <= 1.0, 2.0 * sim, 2.0 + (sim - 1.0))
    summary = timing.realtime_summary(sim, wall, target_rate=1.0, slipped_s=1.0,
                                      late_samples=100)
    assert summary["rate_reached"] == pytest.approx(2.0 / 3.0)
    assert summary["rate_worst_1s"] == pytest.approx(0.5)
    assert not summary["kept_target"] and summary["samples_behind"] == 100
    kept = timing.realtime_summary(sim, sim / 0.5, target_rate=0.5, slipped_s=0.0,
                                   late_samples=0)
    assert kept["kept_target"] and kept["rate_reached"] == pytest.approx(0.5)


@pytest.mark.slow
def test_run_lcm_compare_reports_the_difference_rates_latencies_and_the_rate_reached(tmp_path):
    """`dozer-drake run --lcm --compare` on udpm:// (the test law, 1 s at half real time): what
    it writes agrees with the run's own files, recomputed here."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import dozer_drake

    out = tmp_path / "out"
    repo = Path(dozer_drake.__file__).parents[1]
    env = dict(os.environ, PYTHONPATH=str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    url = f"udpm://239.255.76.67:{7300 + os.getpid() % 200}?ttl=0"
    done = subprocess.run(
        [sys.executable, "-m", "dozer_drake.apps.cli", "run", "plant_stationary", "--lcm",
         "--compare", "--realtime-rate", "0.5", "--set", "duration_s=1", "--out", str(out),
         "--lcm-url", url], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "compare.json").read_text())
    in_process = dozer_drake.simulate(load_scenario("plant_stationary",
                                                    overrides={"duration_s": 1}))
    with np.load(out / "timeseries.npz") as series:
        difference = series["world_error"][:, 0] - in_process.world_error_m
    world = report["world_error"]
    assert world["difference_max_mm"] == pytest.approx(1e3 * np.max(np.abs(difference)))
    assert world["difference_rms_mm"] == pytest.approx(1e3 * np.sqrt(np.mean(difference**2)))
    assert f"difference max {world['difference_max_mm']:.4f} mm" in done.stdout
    bus = report["bus"]
    controller = json.loads((out / "bus_controller.json").read_text())
    assert bus["samples_skipped"] == controller["samples_skipped"]
    assert bus["steps"] + bus["samples_skipped"] == 100  # 1 s of 10 ms samples
    joint = bus["channels"]["DOZER_JOINT"]
    # Every sample the controller stepped for, t = 0.01 ... 0.99, arrived once (t = 1 may come
    # after it ended; the t = 0 one repeats while the machine waits and is not timed).
    assert joint["one_way"]["count"] >= 99 and joint["messages"] >= 100
    # At 0.5x a sample every 20 ms of wall time, if the machine kept its target.
    realtime = report["realtime"]
    assert realtime == json.loads((out / "metrics.json").read_text())["realtime"]
    assert realtime["target_rate"] == 0.5 and 0 < realtime["rate_reached"] <= 0.5 + 0.01
    if realtime["kept_target"]:
        assert joint["rate_hz"] == pytest.approx(50.0, rel=0.1)
    machine = json.loads((out / "bus_machine.json").read_text())
    assert bus["command_age_machine"]["max_ms"] == pytest.approx(machine["command_age_ms_max"])
