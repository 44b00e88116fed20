"""The bus's own latency and throughput on an LCM URL, between two processes.

    python -m dozer_drake.apps.bus_latency [--url URL] [--count N] [--rate HZ] [--sizes N ...]

A pong process (this module with --pong) echoes every `signal_t` it gets on LATENCY_PING back
on LATENCY_PONG; this process sends `count` of them per message size at `rate` and measures
each round trip with time.perf_counter (one clock: the sender's). Half the round trip is the
one-way latency of a message of that size (publish, the kernel's loopback, the subscriber's
decode), without any simulation; both ends keep every message (`bus.channels.QueuedLcm`,
as the controller process does). Then a burst: as many as it can send in one second, and how
many came back. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np
from dozer_drake.bus.channels import DEFAULT_URL, process_lcm
from dozer_drake.bus.dozer_lcm import signal_t

LATENCY_PING, LATENCY_PONG = "DOZER_LATENCY_PING", "DOZER_LATENCY_PONG"


def _pong(url: str, seconds: float) -> None:
    lcm = process_lcm(url)
    lcm.Subscribe(LATENCY_PING, lambda data: lcm.Publish(LATENCY_PONG, data))
    print("ready", flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        lcm.HandleSubscriptions(50)


def _message(sequence: int, size: int) -> bytes:
    message = signal_t()
    message.utime, message.sequence = 0, sequence
    message.value, message.size = [0.0] * size, size
    return message.encode()


def measure(url: str, count: int, rate_hz: float, sizes: list[int]) -> dict:
    """Round trips and a burst against a pong process started here."""
    pong = subprocess.Popen([sys.executable, "-m", "dozer_drake.apps.bus_latency", "--pong",
                             "--url", url, "--seconds", str(60 + count / rate_hz * len(sizes))],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert pong.stdout.readline().strip() == "ready"
        lcm = process_lcm(url)
        back: dict[int, float] = {}
        lcm.Subscribe(LATENCY_PONG, lambda data: back.setdefault(
            signal_t.decode(data).sequence, time.perf_counter()))
        results, sequence = {"url": url}, 0
        for size in sizes:
            sent = {}
            for _ in range(count):
                sequence += 1
                sent[sequence] = time.perf_counter()
                lcm.Publish(LATENCY_PING, _message(sequence, size))
                next_send = sent[sequence] + 1.0 / rate_hz
                while (left := next_send - time.perf_counter()) > 0:
                    lcm.HandleSubscriptions(max(0, int(1e3 * left)))
            lcm.HandleSubscriptions(200)
            one_way_ms = np.array([500.0 * (back[s] - t) for s, t in sent.items() if s in back])
            results[f"size_{size}"] = {
                "bytes": len(_message(0, size)), "sent": count, "returned": len(one_way_ms),
                "one_way_ms_median": float(np.median(one_way_ms)),
                "one_way_ms_p99": float(np.percentile(one_way_ms, 99)),
                "one_way_ms_max": float(np.max(one_way_ms))}
        burst_start, burst = time.perf_counter(), []
        while time.perf_counter() - burst_start < 1.0:
            sequence += 1
            burst.append(sequence)
            lcm.Publish(LATENCY_PING, _message(sequence, 3))
            lcm.HandleSubscriptions(0)
        lcm.HandleSubscriptions(500)
        results["burst_1s_size_3"] = {"sent": len(burst),
                                      "returned": sum(s in back for s in burst)}
        return results
    finally:
        pong.terminate()
        pong.wait()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dozer_drake.apps.bus_latency",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--url", default=DEFAULT_URL)
    parser.add_argument("--count", type=int, default=500)
    parser.add_argument("--rate", type=float, default=100.0, help="messages per second")
    parser.add_argument("--sizes", type=int, nargs="+", default=[3, 2251],
                        help="values per message (3: a body pose; 2251: the terrain's ground "
                             "grid at 0.02 m over 45 m)")
    parser.add_argument("--pong", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.pong:
        _pong(args.url, args.seconds)
        return 0
    print(json.dumps(measure(args.url, args.count, args.rate, args.sizes), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
