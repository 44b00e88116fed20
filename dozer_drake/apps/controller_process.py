"""`dozer-drake controller SCENARIO`: the controller as its own process on LCM.

It builds the controller process's diagram (`bus.processes.build_controller_process`), waits
for the machine's first sensor messages, starts its filters from them, and then steps on the
machine's clock: before the step through each sensor sample t_j it waits for the messages
stamped t_j on every channel it reads, so that it sees what the in-process controller sees
(the sample held before t_j's update), and it publishes each command just after its sample.
If nothing of the machine arrives for `peer_timeout_s` (default 2 Ts; sensors or the machine's
heartbeat) it reports the lost machine and exits with `LOST_PEER_STATUS`. At the end it writes
controller.npz (its logs), solves.csv (NMPC), bus_controller.json (messages received, samples
skipped) and the raw timings of `bus.timing`. Late, it skips to the newest sample rather than
queueing (`ControllerProcess.step`). `replay_controller` runs it offline on an LCM log.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import ApplySimulatorConfig, InitializeParams, Simulator

from dozer_drake.build.controller import set_controller_initial_state
from dozer_drake.build.diagram import SOLVE_LOG
from dozer_drake.build.faults import kill_self, kill_time_s
from dozer_drake.build.lookup import find_system
from dozer_drake.bus.channels import (
    COMMAND_CHANNEL,
    CONTROLLER_STATUS_CHANNEL,
    DEFAULT_URL,
    HEARTBEAT_CHANNEL,
    QueuedLcm,
    process_lcm,
)
from dozer_drake.bus.codec import from_utime, sample_index, to_utime
from dozer_drake.bus.dozer_lcm import signal_t, valve_command_t
from dozer_drake.bus.processes import (
    COMMAND_PUBLISH_OFFSET_S,
    build_controller_process,
    clear_logs,
    collect_logs,
    controller_channels,
    sample_period_s,
)
from dozer_drake.bus.timing import ARRIVAL_PREFIX, CONTROLLER_TIMING
from dozer_drake.control.records import SolveLog
from dozer_drake.errors import UsageError
from dozer_drake.scenario import Scenario

CONTROLLER_LOGS, CONTROLLER_REPORT = "controller.npz", "bus_controller.json"
"""The controller's files in the output folder; the report is written last."""
SOLVE_RECORDS = "solve_records"
"""The NMPC's solve records in controller.npz (samples x RECORD_SIZE, `SolveLog`)."""

SKIP_TO_AFTER_S = 2 * COMMAND_PUBLISH_OFFSET_S
"""A step that skips samples starts this long after the last skipped one: after its instant's
events and its command publish, so that none of them fires."""

LOST_PEER_STATUS = 3
"""The controller's exit status when it lost the machine."""


def first_sample_in_time(newest: int, dead_time_s: float, period_s: float) -> int:
    """The oldest sensor sample a controller that has the samples up to `newest` (indices,
    t = index * period_s) may still step through: the first whose command latch, dead_time_s
    after it (the pilot stage's), is still ahead of the machine's clock at `newest`; the
    newest itself when none is (without a dead time: the newest)."""
    return min(newest, int(math.floor(newest - dead_time_s / period_s + 1e-9)) + 1)


class LostPeer(RuntimeError):
    """No sensor message from the machine within the peer timeout."""


class ControllerProcess:
    """The controller process's diagram in a Simulator, stepped on the machine's sensor stamps
    by `run_controller` (or by a test, beside a `MachineProcess` on one memq:// LCM).

    The diagram has an LCM of its own (memq://): the process keeps the bus's sensor messages
    by sample and hands the diagram's subscribers exactly those of the sample it steps
    through (a subscriber on the bus would hold whichever arrived last, a newer sample's when
    it arrives during a step), and forwards the diagram's commands to the bus."""

    def __init__(self, scenario: Scenario, lcm: DrakeLcm | QueuedLcm):
        self.scenario, self.lcm = scenario, lcm
        self._diagram_lcm = DrakeLcm("memq://")
        self.diagram = build_controller_process(scenario, self._diagram_lcm)
        self._diagram_lcm.Subscribe(COMMAND_CHANNEL, self._forward_command)
        self.command_walls: list[tuple[int, float]] = []
        """(utime, wall time (time.time()) of its publish on the bus) of each command."""
        self.simulator = Simulator(self.diagram)
        ApplySimulatorConfig(scenario.simulator, self.simulator)
        self.context = self.simulator.get_mutable_context()
        self.period_s = sample_period_s(scenario)
        self.dead_time_s = scenario.delays.valve_dead_time_s
        self.step_index = 0
        self.received = 0
        self.last_arrival = time.monotonic()
        self.skipped: list[int] = []
        """The indices of the sensor samples skipped (t = index * period_s)."""
        self.step_walls: list[tuple[int, float, float]] = []
        """(sample index, wall time (time.time()) at the step's start, and at its end, when
        its command has been published), per step."""
        self.arrivals: dict[str, list[tuple[int, float]]] = {}
        """Per channel read, (utime, wall time of arrival (time.time())) of each message."""
        self.channels = list(controller_channels(find_system(self.diagram, "controller"))
                              .values())
        self.samples: dict[str, dict[int, bytes]] = {channel: {} for channel in self.channels}
        """Per channel read, the messages received and not yet stepped through, by sample
        index (the first of each)."""
        for channel in self.channels:
            self.lcm.Subscribe(channel, lambda data, channel=channel: self._on_signal(channel,
                                                                                     data))
        self.lcm.Subscribe(HEARTBEAT_CHANNEL, self._on_heartbeat)
        self.heartbeats = 0

    def _forward_command(self, data: bytes) -> None:
        self.command_walls.append((valve_command_t.decode(data).utime, time.time()))
        self.lcm.Publish(COMMAND_CHANNEL, data)

    def _on_heartbeat(self, data: bytes) -> None:
        self.heartbeats += 1
        self.last_arrival = time.monotonic()

    def _on_signal(self, channel: str, data: bytes) -> None:
        utime = signal_t.decode(data).utime
        self.arrivals.setdefault(channel, []).append((utime, time.time()))
        index = sample_index(from_utime(utime), self.period_s) - 1  # step_index counts from 0
        if index >= self.step_index:
            self.samples[channel].setdefault(index, data)
        self.received += 1
        self.last_arrival = time.monotonic()

    @property
    def next_time(self) -> float:
        """The sensor sample the next step processes."""
        return self.step_index * self.period_s

    def complete(self) -> set[int]:
        """The sensor samples (indices: t = index * period_s) every channel read has
        delivered, not yet stepped through."""
        return set.intersection(*(set(messages) for messages in self.samples.values()))

    def newest_index(self) -> int:
        """The newest sensor sample every channel read has delivered; -1 before one has."""
        return max(self.complete(), default=-1)

    def _deliver(self, index: int) -> None:
        """The messages of sample `index` into the diagram's subscribers (taken into the
        context at the next step's start), and older ones forgotten."""
        for channel, messages in self.samples.items():
            self._diagram_lcm.Publish(channel, messages[index])
            for old in [k for k in messages if k < index]:
                del messages[old]
        self._diagram_lcm.HandleSubscriptions(0)

    def ready(self) -> bool:
        """Whether every channel has delivered the sample of the next step."""
        return self.newest_index() >= self.step_index

    def start(self) -> None:
        """Takes the received t = 0 messages into the context, starts the filters from them,
        and the logs from t = 0 (the second Initialize)."""
        self._deliver(0)
        self.simulator.Initialize()
        controller = find_system(self.diagram, "controller")
        set_controller_initial_state(controller,
                                     controller.GetMyMutableContextFromRoot(self.context))
        clear_logs(self.diagram, self.context)
        self.simulator.Initialize()

    def step(self) -> None:
        """Through the next sensor sample t_j (its updates) to just after it, where the command
        of a controller sample is published; then the controller's status (CONTROLLER_STATUS_
        CHANNEL).

        Late, it skips the samples it is too late for (`first_sample_in_time`): with the
        machine's newest sample t_n on every channel, the samples whose command latch (the
        pilot stage's dead time after them) the machine's clock has passed, up to the newest;
        so a controller behind by less than the dead time steps through every sample, and
        without a dead time it takes the newest. It goes on with sample t_m, the oldest one
        still in time: samples j..m-1 are not processed (`skipped`), as if they had never
        come. The context jumps to just after t_(m-1)'s command publish
        (SKIP_TO_AFTER_S; the Simulator initialised there without initialisation events, so
        that the loggers log nothing and the publisher repeats nothing), so no event of the
        skipped samples fires (no filter update and no solve for them; the controller's few
        continuous states, the spool predictor and the load observer, are not integrated over
        the gap), and the step hands the subscribers t_m's messages. A command always carries
        its own sample's stamp, so the valve driver ages it on the machine's clock. The first
        step (t = 0) never skips."""
        complete = self.complete()
        in_time = first_sample_in_time(max(complete), self.dead_time_s, self.period_s)
        # The oldest complete one still in time (an incomplete one before it lost a message).
        target = min(k for k in complete if k >= max(in_time, self.step_index))
        if self.step_index > 0 and target > self.step_index:
            self.skipped.extend(range(self.step_index, target))
            self.context.SetTime((target - 1) * self.period_s + SKIP_TO_AFTER_S)
            self.simulator.Initialize(InitializeParams(suppress_initialization_events=True))
            self.step_index = target
        start = time.time()
        self._deliver(self.step_index)
        self.simulator.AdvanceTo(self.next_time + COMMAND_PUBLISH_OFFSET_S)
        self._diagram_lcm.HandleSubscriptions(0)  # its command, if it sent one, to the bus
        self.step_walls.append((self.step_index, start, time.time()))
        status = signal_t()
        status.utime, status.sequence = to_utime(self.next_time), self.step_index + 1
        status.value, status.size = [self.next_time], 1
        self.lcm.Publish(CONTROLLER_STATUS_CHANNEL, status.encode())
        self.step_index += 1

    def solve_log(self) -> SolveLog | None:
        if self.scenario.controller != "nmpc":
            return None
        controller = find_system(self.diagram, "controller")
        latest = controller.GetOutputPort("solve_record").Eval(
            controller.GetMyContextFromRoot(self.context))
        return SolveLog.from_vector_log(find_system(self.diagram, SOLVE_LOG).FindLog(
            self.context), latest)

    def wait_ready(self, timeout_s: float, stall_s: float = math.inf) -> None:
        """Handles LCM until `ready`; LostPeer after timeout_s without any message of the
        machine (sensors or heartbeat), or after stall_s without the sample awaited."""
        start = self.last_arrival = time.monotonic()
        while not self.ready():
            now = time.monotonic()
            left = timeout_s - (now - self.last_arrival)
            if left <= 0:
                raise LostPeer(
                    f"no message from the machine for {1e3 * (now - self.last_arrival):.0f} "
                    f"ms (timeout {1e3 * timeout_s:.0f} ms; waiting for the sample of "
                    f"t = {self.next_time:.3f} s)")
            if now - start > stall_s:
                raise LostPeer(f"the machine sent no sample of t = {self.next_time:.3f} s for "
                               f"{stall_s:g} s (its heartbeat goes on: a stalled simulation)")
            self.lcm.HandleSubscriptions(max(1, int(math.ceil(1e3 * left))))


def write_controller_outputs(process: ControllerProcess, out: Path, status: str) -> None:
    """controller.npz (the controller-side logs), solves.csv (NMPC) and bus_controller.json."""
    from dozer_drake.analysis.outputs import write_solves_csv
    from dozer_drake.simulation import SimulationResult

    out.mkdir(parents=True, exist_ok=True)
    logs = collect_logs(process.diagram, process.context)
    log = process.solve_log()
    records = {} if log is None else {SOLVE_RECORDS: log.vectors()}
    np.savez_compressed(out / CONTROLLER_LOGS, **logs, **records)
    if log is not None:
        write_solves_csv(SimulationResult(process.scenario, logs, 0.0, 0, log), out / "solves.csv")
    report = {"status": status, "steps": process.step_index,
              "last_step_time_s": process.next_time - process.period_s,
              "sensor_messages_received": process.received,
              "heartbeats_received": process.heartbeats,
              "samples_skipped": len(process.skipped),
              "first_skipped_s": (round(process.skipped[0] * process.period_s, 6)
                                  if process.skipped else None)}
    if log is not None and log.records:
        wall_ms = log.array("wall_ms")
        report |= {"solves": len(log.records), "solve_ms_median": float(np.median(wall_ms)),
                   "solve_ms_max": float(np.max(wall_ms))}
    np.savez_compressed(
        out / CONTROLLER_TIMING, period_s=process.period_s,
        skipped=np.array(process.skipped, dtype=int),
        step_walls=np.array(process.step_walls, dtype=float).reshape(-1, 3),
        command_walls=np.array(process.command_walls, dtype=float).reshape(-1, 2),
        **{f"{ARRIVAL_PREFIX}{channel}": np.array(rows, dtype=float).reshape(-1, 2)
           for channel, rows in process.arrivals.items()})
    (out / CONTROLLER_REPORT).write_text(json.dumps(report, indent=2) + "\n")


def run_controller(scenario: Scenario, url: str = DEFAULT_URL,
                   out_dir: str | Path | None = None, wait_s: float = 60.0,
                   peer_timeout_s: float | None = None, quiet: bool = False) -> int:
    """Runs the controller process until the machine's scenario.duration_s; returns its exit
    status: 0, or LOST_PEER_STATUS when the machine stopped sending (reported on stderr)."""
    out = Path(out_dir) if out_dir is not None else Path("out") / scenario.name
    timeout = (2.0 * scenario.nmpc.timing.sample_time_s if peer_timeout_s is None
               else peer_timeout_s)
    process = ControllerProcess(scenario, process_lcm(url))
    if not quiet:
        print(f"controller: {scenario.name} on {url}: waiting for the machine", flush=True)
    try:
        process.wait_ready(wait_s)
    except LostPeer as error:
        raise UsageError(f"no machine on {url}: {error}") from error
    process.start()
    steps = int(math.floor(scenario.duration_s / process.period_s + 1e-9))
    status = "done"
    kill_at = kill_time_s(scenario, "controller")  # a ProcessKill fault
    try:
        while process.step_index < steps:
            if kill_at is not None and process.next_time >= kill_at - 1e-9:
                kill_self()
            process.wait_ready(timeout, stall_s=wait_s)
            process.step()
    except LostPeer as error:
        status = f"lost the machine: {error}"
        print(f"dozer-drake controller: {status}", file=sys.stderr, flush=True)
    write_controller_outputs(process, out, status)
    if not quiet:
        print(f"controller: {status} after {process.step_index} steps; outputs in {out}/",
              flush=True)
    return 0 if status == "done" else LOST_PEER_STATUS


def read_sensor_log(path: str | Path, channels: list[str]) -> dict[str, dict[int, bytes]]:
    """The sensor messages of an LCM log (lcm-logger's, or `record_bus`'s) on those channels:
    channel -> {utime: the first message with that stamp} (the machine repeats its t = 0
    samples while it waits for the controller)."""
    try:
        import lcm
    except ImportError as error:
        raise UsageError("reading an LCM log needs the lcm package: pip install lcm (the "
                         "`lcm` extra)") from error

    samples: dict[str, dict[int, bytes]] = {channel: {} for channel in channels}
    log = lcm.EventLog(str(path), "r")
    try:
        for event in log:
            if event.channel in samples:
                stamp = signal_t.decode(event.data).utime
                samples[event.channel].setdefault(stamp, event.data)
    finally:
        log.close()
    return samples


def replay_controller(scenario: Scenario, log_path: str | Path,
                      out_dir: str | Path | None = None, quiet: bool = False) -> int:
    """The controller offline on the sensor messages of an LCM log: each sample fed in its
    step, in order (through a memq:// LCM), as fast as the controller goes; writes the
    outputs of `run_controller` and returns 0, or LOST_PEER_STATUS where the log ends early
    (reported on stderr)."""
    out = Path(out_dir) if out_dir is not None else Path("out") / scenario.name
    lcm = DrakeLcm("memq://")
    process = ControllerProcess(scenario, lcm)
    samples = read_sensor_log(log_path, process.channels)
    steps = int(math.floor(scenario.duration_s / process.period_s + 1e-9))
    status = "done"
    for j in range(steps):
        stamp = to_utime(process.next_time)
        missing = [channel for channel in samples if stamp not in samples[channel]]
        if missing:
            status = f"the log has no sample of t = {process.next_time:.3f} s on {missing}"
            print(f"dozer-drake controller: {status}", file=sys.stderr, flush=True)
            break
        for channel, messages in samples.items():
            lcm.Publish(channel, messages[stamp])
        lcm.HandleSubscriptions(0)
        if j == 0:
            process.start()
        process.step()
    write_controller_outputs(process, out, status)
    if not quiet:
        print(f"controller: replayed {log_path}: {status} after {process.step_index} steps; "
              f"outputs in {out}/", flush=True)
    return 0 if status == "done" else LOST_PEER_STATUS


def _run(args: argparse.Namespace) -> int:
    from dozer_drake.apps.process_args import load_process_scenario

    scenario = load_process_scenario(args)
    if args.replay is not None:
        if not Path(args.replay).is_file():
            raise UsageError(f"--replay {args.replay!r}: no such LCM log file")
        return replay_controller(scenario, args.replay, args.out, args.quiet)
    return run_controller(scenario, args.lcm_url, args.out, args.wait_s, args.peer_timeout_s,
                          args.quiet)


def add_subcommand(subparsers) -> None:
    from dozer_drake.apps.process_args import add_process_arguments

    parser = subparsers.add_parser(
        "controller", help="run the controller as its own process on LCM",
        description="Runs the controller (estimation, previewer, NMPC, or the test law) on the "
                    "sensor messages of `dozer-drake machine` and publishes its valve commands; "
                    "exits with status 3 when the machine stops sending for the peer timeout. "
                    "Writes controller.npz, solves.csv (NMPC) and bus_controller.json.")
    add_process_arguments(parser)
    parser.add_argument("--peer-timeout-s", type=float, default=None, metavar="S",
                        help="the machine is lost after S s without a sensor message "
                             "(default: 2 sample times)")
    parser.add_argument("--replay", metavar="LCMLOG", default=None,
                        help="run offline on the sensor messages of an LCM log (lcm-logger's) "
                             "instead of the bus, each sample in its step")
    parser.set_defaults(func=_run)
