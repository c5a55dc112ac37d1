"""A HASOMED P24 emulator on a pseudo-terminal: it speaks ScienceMode 4 (frames found, unstuffed
and checked by the library's own ``Protocol``; the host's packets decoded as the library encodes
them, :mod:`.protocol`), answers every packet with its acknowledgement, fires low-level pulses on
arrival and runs mid-level patterns on its own clock, and records what reached the wire.

Like the device it stops stimulating when the host has been silent for ``keep_alive_timeout``
(2 s on the P24) and records that as a lapse. Injections for tests: an error result on the next
acknowledgements of a command (``inject_error``), a delay before answering (``delay``), silence
(``silent``: reads but never answers), a disconnect and a reconnect (the pseudo-terminal closed
and opened again behind the same ``link`` path, as udev re-creates /dev/ttyACM0).

    fes_device_emulator --link /tmp/p24 [--record pulses.jsonl]   # a dry run: fes_device port:=/tmp/p24
"""

import argparse
import dataclasses
import json
import os
import select
import signal
import threading
import time
import tty

from science_mode_4.protocol.commands import Commands
from science_mode_4.protocol.types import ResultAndError, StimStatus

from elbow_motor_program.devices.protocol import (
    ACK_OF,
    FrameReader,
    Reply,
    decode_channel_config,
    decode_mid_level_update,
    frame,
)

KEEP_ALIVE_TIMEOUT = 2.0  # s, the P24's
DEVICE_ID = "EMU2400001"
FIRMWARE = (1, 0, 23)
SCIENCE_MODE = (4, 0, 0)


@dataclasses.dataclass(frozen=True)
class WirePulse:
    """A pulse the emulated device fired: when (time.time(), s), device channel, positive
    phase current [A] and width [s], the layer ("low_level" or "mid_level")."""

    time: float
    channel: int
    current: float
    width: float
    layer: str


class P24Emulator:
    """The emulated device. ``start()`` opens the pseudo-terminal (``port``: its path, or
    ``link`` when given) and serves it in a thread until ``close()``."""

    def __init__(self, link=None, keep_alive_timeout=KEEP_ALIVE_TIMEOUT):
        self.link = link
        self.keep_alive_timeout = keep_alive_timeout
        self.pulses = []  # WirePulse, every pulse fired
        self.packets = []  # (time, command name, payload) of every packet received
        self.lapses = []  # times the keep-alive lapsed while stimulating
        self.stops = []  # (time, command name) of stop packets received
        self.errors_sent = []  # (time, command name, result name)
        self.delay = 0.0  # s before each answer
        self.silent = False  # read, never answer
        self.status = StimStatus.NO_LEVEL_INITIALIZED
        self._inject = {}  # command -> [result, remaining count]
        self._pattern = {}  # mid level: channel -> (period, current, width, next time)
        self._lock = threading.Lock()
        self._master = None
        self._slave = None
        self._thread = None
        self._running = False
        self._last_packet = time.monotonic()

    # -- life cycle ---------------------------------------------------------------------------------
    @property
    def port(self):
        return self.link or self._slave_name

    def start(self):
        self._open()
        self._running = True
        self._thread = threading.Thread(target=self._serve, daemon=True, name="p24-emulator")
        self._thread.start()
        return self

    def _open(self):
        master, slave = os.openpty()
        tty.setraw(slave)
        self._master, self._slave = master, slave
        self._slave_name = os.ttyname(slave)
        if self.link:
            tmp = self.link + ".new"
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self._slave_name, tmp)
            os.replace(tmp, self.link)
        self._reader = FrameReader()
        self.status = StimStatus.NO_LEVEL_INITIALIZED
        self._pattern = {}

    def disconnect(self):
        """The cable pulled: the pseudo-terminal closes (the host's reads and writes fail) and
        the link disappears; stimulation stops as on the device."""
        with self._lock:
            master, slave = self._master, self._slave
            self._master = self._slave = None
            if self.link and os.path.lexists(self.link):
                os.unlink(self.link)
            self.status = StimStatus.NO_LEVEL_INITIALIZED
            self._pattern = {}
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)

    def reconnect(self):
        """The device plugged in again (a fresh device state behind the same link)."""
        with self._lock:
            self._open()

    def close(self):
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.disconnect()

    def __enter__(self):
        return self.start()

    def __exit__(self, *_):
        self.close()

    # -- injections ---------------------------------------------------------------------------------
    def inject_error(self, command, result=ResultAndError.ELECTRODE_ERROR, count=1):
        """Answer the next ``count`` packets of ``command`` with ``result``."""
        with self._lock:
            self._inject[Commands(command)] = [ResultAndError(result), count]

    # -- serving ------------------------------------------------------------------------------------
    def _serve(self):
        while self._running:
            with self._lock:
                master = self._master
            if master is None:
                time.sleep(0.005)
                continue
            try:  # asleep until the host writes (or the next pattern pulse, the keep-alive check)
                ready, _, _ = select.select([master], [], [], self._timeout())
                data = os.read(master, 4096) if ready else b""
            except OSError:
                time.sleep(0.005)
                continue
            now = time.time()
            for command, number, payload in self._reader.feed(data):
                self._last_packet = time.monotonic()
                self._handle(now, command, number, payload)
            self._run_pattern(now)
            self._check_keep_alive(now)

    def _timeout(self):
        """How long the serving thread may sleep [s]: until the next mid-level pulse, at most
        0.02 s (the disconnect and keep-alive checks)."""
        if self.status == StimStatus.MID_LEVEL_RUNNING and self._pattern:
            due = min(entry[3] for entry in self._pattern.values())
            return min(max(due - time.time(), 0.0), 0.02)
        return 0.02

    def _check_keep_alive(self, now):
        stimulating = self.status in (StimStatus.LOW_LEVEL_INITIALIZED, StimStatus.MID_LEVEL_RUNNING)
        if stimulating and time.monotonic() - self._last_packet > self.keep_alive_timeout:
            self.lapses.append(now)
            self.status = StimStatus.NO_LEVEL_INITIALIZED
            self._pattern = {}

    def _run_pattern(self, now):
        if self.status != StimStatus.MID_LEVEL_RUNNING:
            return
        for channel, (period, current, width, due) in list(self._pattern.items()):
            while due <= now:
                if current > 0.0 and width > 0.0:
                    self.pulses.append(WirePulse(due, channel, current, width, "mid_level"))
                due += period
            self._pattern[channel] = (period, current, width, due)

    def _handle(self, now, command, number, payload):
        try:
            command = Commands(command)
        except ValueError:
            self._answer(Commands.UNKNOWN_COMMAND, number, [ResultAndError.INVALID_CMD_ERROR])
            return
        self.packets.append((now, command.name, bytes(payload)))
        result = ResultAndError.NO_ERROR
        injected = self._inject.get(command)
        if injected and injected[1] > 0:
            result = injected[0]
            injected[1] -= 1
            self.errors_sent.append((now, command.name, result.name))
        data = [result]
        if command == Commands.GET_DEVICE_ID:
            data += list(DEVICE_ID.encode())
        elif command == Commands.GET_EXTENDED_VERSION:
            data += [*FIRMWARE, *SCIENCE_MODE, 0, 0, 0, 0, 0, 0]
        elif command == Commands.GET_STIM_STATUS:
            data += [int(self.status), 6 if self.status != StimStatus.NO_LEVEL_INITIALIZED else 0]
        elif command == Commands.LOW_LEVEL_INIT:
            if result == ResultAndError.NO_ERROR:
                self.status = StimStatus.LOW_LEVEL_INITIALIZED
        elif command == Commands.LOW_LEVEL_CHANNEL_CONFIG:
            config = decode_channel_config(payload)
            if self.status != StimStatus.LOW_LEVEL_INITIALIZED:
                data = [ResultAndError.NOT_INITIALIZED]
            elif result == ResultAndError.NO_ERROR and config.execute:
                first = config.points[0]
                if first.current != 0.0 and first.duration > 0.0:
                    self.pulses.append(WirePulse(now, config.channel, abs(first.current),
                                                 first.duration, "low_level"))
            connector, channel = (config.channel - 1) // 4, (config.channel - 1) % 4
            data += [channel | (connector << 4), 0]
        elif command in (Commands.LOW_LEVEL_STOP, Commands.MID_LEVEL_STOP):
            self.stops.append((now, command.name))
            self.status = StimStatus.NO_LEVEL_INITIALIZED
            self._pattern = {}
        elif command == Commands.MID_LEVEL_INIT:
            if result == ResultAndError.NO_ERROR:
                self.status = StimStatus.MID_LEVEL_INITIALIZED
        elif command == Commands.MID_LEVEL_UPDATE:
            if self.status not in (StimStatus.MID_LEVEL_INITIALIZED, StimStatus.MID_LEVEL_RUNNING):
                data = [ResultAndError.NOT_INITIALIZED]
            elif result == ResultAndError.NO_ERROR:
                self.status = StimStatus.MID_LEVEL_RUNNING
                previous, self._pattern = self._pattern, {}
                for channel in decode_mid_level_update(payload):
                    first = channel.points[0]
                    due = previous[channel.channel][3] if channel.channel in previous else now
                    self._pattern[channel.channel] = (channel.period, abs(first.current),
                                                      first.duration, due)
        elif command == Commands.MID_LEVEL_GET_CURRENT_DATA:
            active = 0
            for channel in self._pattern:
                active |= 1 << (channel - 1)
            data += [4, active, 0, 0, 0, 0]
        self._answer(ACK_OF.get(command, Commands.UNKNOWN_COMMAND), number, data)

    def _answer(self, command, number, data):
        if self.silent:
            return
        if self.delay > 0.0:
            time.sleep(self.delay)
        with self._lock:
            master = self._master
        if master is None:
            return
        try:
            os.write(master, frame(Reply(command, number, [int(d) for d in data])))
        except OSError:
            pass


def main(argv=None):
    parser = argparse.ArgumentParser(description="A HASOMED P24 emulator (ScienceMode 4) on a "
                                                 "pseudo-terminal, for dry runs of fes_device.")
    parser.add_argument("--link", default="/tmp/p24", help="path of the port (a symlink to the "
                                                           "pseudo-terminal; default /tmp/p24)")
    parser.add_argument("--record", metavar="FILE",
                        help="append every pulse fired to FILE, one JSON object a line: time "
                             "[s, wall clock], channel (1-8), current [A], width [s], layer "
                             "(written every second and at the end)")
    args = parser.parse_args(argv)
    stop = _Stop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, stop.handle)
    emulator = P24Emulator(link=args.link).start()
    print(f"P24 emulator on {emulator.port} (-> {emulator._slave_name}); Ctrl-C stops it",
          flush=True)
    count = recorded = 0
    next_report = time.monotonic() + 1.0
    try:
        while not stop.done():
            time.sleep(0.05)
            if time.monotonic() < next_report:
                continue
            next_report += 1.0
            recorded = _record(args.record, emulator.pulses, recorded)
            if len(emulator.pulses) != count:
                count = len(emulator.pulses)
                last = emulator.pulses[-1]
                print(f"{count} pulses; last: channel {last.channel}, {last.current * 1e3:.1f} mA, "
                      f"{last.width * 1e6:.0f} us", flush=True)
    finally:
        emulator.close()
        _record(args.record, emulator.pulses, recorded)
        print(f"P24 emulator closed: {len(emulator.pulses)} pulses, {len(emulator.stops)} stops",
              flush=True)
    return 0


class _Stop:
    """SIGINT or SIGTERM: the device keeps answering for CLOSE_GRACE (a host stopped by the same
    Ctrl-C still gets its stop acknowledged, as from a real device), then closes; a signal
    within REPEAT_GRACE of the first is the same request (Ctrl-C reaches the process group and a
    launch forwards it), a later one closes at once."""

    CLOSE_GRACE = 1.0  # s
    REPEAT_GRACE = 0.5  # s

    def __init__(self):
        self.since = None
        self.now = False

    def handle(self, _signum, _frame):
        if self.since is None:
            self.since = time.monotonic()
        elif time.monotonic() - self.since > self.REPEAT_GRACE:
            self.now = True

    def done(self):
        return self.now or (self.since is not None
                            and time.monotonic() - self.since >= self.CLOSE_GRACE)


def _record(path, pulses, done):
    """Append ``pulses[done:]`` to ``path`` (JSON lines); the new count."""
    if path is None:
        return len(pulses)
    new = pulses[done:]
    if new:
        with open(path, "a") as stream:
            for pulse in new:
                stream.write(json.dumps(dataclasses.asdict(pulse)) + "\n")
    return done + len(new)


if __name__ == "__main__":
    raise SystemExit(main())
