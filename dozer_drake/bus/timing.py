"""What the two processes measure of the bus in a run, and its summaries: message rates and
one-way latencies per channel, the loop latency from a sensor sample to the command computed
from it, and how well the machine kept its real-time target.

Both processes run on one computer, so their wall clocks (time.time()) are one clock: a
one-way latency is the receiver's wall time of arrival minus the sender's wall time of the
publish. The machine writes `MACHINE_TIMING`, the controller `CONTROLLER_TIMING` into the run's
folder; `bus_summary` joins them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dozer_drake.bus.channels import COMMAND_CHANNEL

MACHINE_TIMING, CONTROLLER_TIMING = "bus_timing_machine.npz", "bus_timing_controller.npz"
"""The raw timings each process writes into the run's folder."""

ARRIVAL_PREFIX = "arrivals_"
"""CONTROLLER_TIMING's arrays "arrivals_<CHANNEL>": rows [utime, wall time of arrival (s)]."""


def latency_summary(ms: np.ndarray) -> dict:
    """count, median, p99 and max of latencies (ms); None values when there are none."""
    ms = np.asarray(ms, dtype=float)
    if ms.size == 0:
        return {"count": 0, "median_ms": None, "p99_ms": None, "max_ms": None}
    return {"count": int(ms.size), "median_ms": float(np.median(ms)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(np.max(ms))}


def commands_after_latch(age_ms: np.ndarray, dead_time_s: float) -> int:
    """How many commands, by their age on arrival at the machine (machine ms), came too late
    for the instant the in-process valve takes them: the pilot stage latches the driver's
    command at stamp + dead_time_s, seeing what had arrived before that instant (an age of
    the dead time is late); without a dead time the command acts from its arrival, on time
    only at its stamp itself (age 0, as in lock-step)."""
    age_ms = np.asarray(age_ms, dtype=float)
    if dead_time_s == 0:
        return int(np.sum(age_ms > 1e-6))
    return int(np.sum(age_ms >= 1e3 * dead_time_s - 1e-6))


def first_by_key(rows: np.ndarray) -> dict[int, float]:
    """{key: value} of rows [key, value], the first row of each key (a message received twice,
    or the machine's t = 0 samples repeated while it waited, counts once)."""
    first: dict[int, float] = {}
    for key, value in np.asarray(rows, dtype=float).reshape(-1, 2):
        first.setdefault(int(round(key)), float(value))
    return first


def one_way_ms(sent: dict[int, float], received: dict[int, float]) -> np.ndarray:
    """The latencies (ms) of the messages in both, by key: received minus sent wall time."""
    keys = sorted(set(sent) & set(received))
    return np.array([1e3 * (received[k] - sent[k]) for k in keys])


def rate_hz(walls) -> float | None:
    """Messages per second of wall time over the span of their arrivals (None below two)."""
    walls = np.sort(np.asarray(list(walls), dtype=float))
    if walls.size < 2 or walls[-1] <= walls[0]:
        return None
    return float((walls.size - 1) / (walls[-1] - walls[0]))


def realtime_summary(sim_s: np.ndarray, wall_s: np.ndarray, target_rate: float,
                     slipped_s: float, late_samples: int) -> dict:
    """How the machine kept its real-time target: the rate reached over the run (simulated time
    per wall time) and over its slowest second of simulated time, with the wall time it fell
    behind its schedule (and did not make up) and the samples at which it did."""
    sim_s, wall_s = np.asarray(sim_s, float), np.asarray(wall_s, float)
    reached = worst = None
    if sim_s.size >= 2 and wall_s[-1] > wall_s[0]:
        reached = float((sim_s[-1] - sim_s[0]) / (wall_s[-1] - wall_s[0]))
        ends = np.searchsorted(sim_s, sim_s + 1.0 - 1e-9)
        windows = [(sim_s[e] - sim_s[i]) / (wall_s[e] - wall_s[i])
                   for i, e in enumerate(ends) if e < sim_s.size and wall_s[e] > wall_s[i]]
        worst = float(min(windows)) if windows else reached
    return {"target_rate": target_rate, "rate_reached": reached, "rate_worst_1s": worst,
            "kept_target": bool(reached is not None and late_samples == 0),
            "samples_behind": int(late_samples), "slipped_s": float(slipped_s)}


def bus_summary(folder: str | Path, dead_time_s: float) -> dict:
    """Joins the two processes' timings in folder: per channel, messages, rate (per second of
    wall time) and one-way latency; the loop latency from the machine's publish of a sample
    to its arrival back as the command of that sample (wall ms and machine ms, the command's
    age at the valve driver), and the commands later than the pilot stage's latch at
    stamp + dead_time_s (each taken one sample time late, or never). A sample's publish time
    is the start of the machine's advance that published it (`apps.machine_process.
    advance_paced`: a 1 us advance, whose wall time `publish_advance_wall` bounds how much
    that overstates the latencies measured from it)."""
    folder = Path(folder)
    with np.load(folder / MACHINE_TIMING) as machine, np.load(folder / CONTROLLER_TIMING) as ctrl:
        # [utime, wall at the start and at the end of the advance that published it]
        samples = machine["sample_walls"]
        published = first_by_key(samples[:, :2])  # utime -> wall of the publish
        commands = machine["commands"]  # [machine time, sequence, stamp (s), wall]
        running = commands[commands[:, 0] > 0]
        steps = ctrl["step_walls"]  # [sample index, wall at start, wall at end]
        period_s = float(ctrl["period_s"])
        on_sample = np.abs(samples[:, 0] / (1e6 * period_s)
                           - np.round(samples[:, 0] / (1e6 * period_s))) < 1e-6
        channels = {}
        for name in ctrl.files:
            if not name.startswith(ARRIVAL_PREFIX):
                continue
            rows = ctrl[name]
            arrived = first_by_key(rows[rows[:, 0] > 0])
            channels[name[len(ARRIVAL_PREFIX):]] = {
                "messages": int(len(rows)), "rate_hz": rate_hz(arrived.values()),
                "one_way": latency_summary(one_way_ms(published, arrived))}
        stamps = np.round(1e6 * running[:, 2]).astype(int)
        arrived_commands = first_by_key(np.column_stack([stamps, running[:, 3]]))
        sent_commands = first_by_key(ctrl["command_walls"])
        channels[COMMAND_CHANNEL] = {
            "messages": int(len(commands)), "rate_hz": rate_hz(arrived_commands.values()),
            "one_way": latency_summary(one_way_ms(sent_commands, arrived_commands))}
        age_ms = 1e3 * (running[:, 0] - running[:, 2])
        late = commands_after_latch(age_ms, dead_time_s)
        return {"channels": channels,
                "loop_latency_wall": latency_summary(one_way_ms(published, arrived_commands)),
                "command_age_machine": latency_summary(age_ms),
                "publish_advance_wall": latency_summary(
                    1e3 * (samples[on_sample, 2] - samples[on_sample, 1])),
                "dead_time_ms": 1e3 * dead_time_s, "commands_after_latch": late,
                "samples_skipped": int(ctrl["skipped"].size), "steps": int(len(steps))}
