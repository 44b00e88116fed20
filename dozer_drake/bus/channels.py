"""The LCM channels between the machine and the controller, and the default LCM URL.

Each machine output a controller may read (`SENSED_CHANNELS`) goes out on its own channel as a
`dozer_lcm.signal_t`, one message per sample; the valve command comes back on
`COMMAND_CHANNEL` as a `dozer_lcm.valve_command_t`, one per controller sample time.
"""

from __future__ import annotations

DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"
"""LCM's own default multicast group, kept on this host (ttl=0)."""

COMMAND_CHANNEL = "DOZER_VALVE_COMMAND"

HEARTBEAT_CHANNEL = "DOZER_MACHINE_HEARTBEAT"
"""The machine process's heartbeat: a `signal_t` every sensor period of wall time from a thread
of its own (value: [the machine's simulated time (s)]), so that a controller tells a machine
that is gone from one whose simulation runs slower than real time for a while."""

CONTROLLER_STATUS_CHANNEL = "DOZER_CONTROLLER_STATUS"
"""The controller's progress: a `signal_t` after each of its steps (utime: the sensor sample it
stepped through; value: [that time (s)]), which a synchronous machine
(`dozer-drake machine --sync`) waits for before it publishes the next sample."""

SENSED_SIGNALS = ("joint", "pressures", "body_pose", "body_velocity", "spool",
                  "body_acceleration", "ground")
"""The machine's output ports a controller may read (`build.machine.build_machine`; "spool"
and "ground" only when the machine has them), each on `channel(name)`."""


def channel(signal: str) -> str:
    """The channel of a machine output: "joint" -> "DOZER_JOINT"."""
    return f"DOZER_{signal.upper()}"


SENSED_CHANNELS = {name: channel(name) for name in SENSED_SIGNALS}


class QueuedLcm:
    """A process's own link to the bus through the lcm package (`lcm.LCM`), every message
    delivered: a DrakeLcm subscription keeps one undelivered message (the oldest: a controller
    busy for two sensor periods would get the older sample and lose the newer), and pydrake's
    Subscribe gives no handle to change its queue. It offers the three calls the processes
    make of a DrakeLcm (Subscribe, Publish, HandleSubscriptions)."""

    QUEUE_CAPACITY = 1000
    """Messages kept per subscription until handled (10 s of one sensor channel)."""

    def __init__(self, url: str):
        import lcm

        self._lcm = lcm.LCM(url)  # raises RuntimeError on a URL it cannot open

    def Subscribe(self, channel: str, handler) -> None:  # noqa: N802 - DrakeLcm's name
        subscription = self._lcm.subscribe(f"^{channel}$", lambda _, data: handler(data))
        subscription.set_queue_capacity(self.QUEUE_CAPACITY)

    def Publish(self, channel: str, data: bytes) -> None:  # noqa: N802
        self._lcm.publish(channel, data)

    def HandleSubscriptions(self, timeout_millis: int) -> int:  # noqa: N802
        """Handles every message waiting, waiting up to timeout_millis for a first one; the
        number handled."""
        handled = 0
        timeout = max(0, int(timeout_millis))
        while self._lcm.handle_timeout(timeout) > 0:
            handled += 1
            timeout = 0
        return handled


def process_lcm(url: str):
    """The bus for a process's own subscriptions: a `QueuedLcm` when the lcm package is
    installed (the `lcm` extra), else a DrakeLcm (a late controller may then take an older
    sample than the newest, and lose the ones between)."""
    try:
        return QueuedLcm(url)
    except ImportError:
        from pydrake.lcm import DrakeLcm

        return DrakeLcm(url)
