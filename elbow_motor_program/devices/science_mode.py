"""The ScienceMode 4 bridge: stimulation commands in, a HASOMED P24/I24 driven on the wire, with
the safety in the bridge itself, independent of upstream (ROS-free; the node ``fes_device`` only
converts messages).

Every command is checked whole before anything is sent: its stamp (zero, more than
``max_lateness`` in the past or more than ``max_lead`` ahead: refused), every channel in the
channel map, finite values, pulse width and current within the calibration's limits and the
device's (:mod:`.protocol`), the change of the modulated quantity from the last pulse sent within
``max_step``, the frequency within 1-100 Hz. A command outside them is refused whole with a
sentence, nothing of it is sent, and stimulation is stopped. Stimulation is also stopped (the
device's stop sent and its acknowledgement awaited) on the upstream watchdog
(``watchdog_timeout`` without a command while stimulating), an all-zero command, a device error,
an acknowledgement missing for ``ack_timeout`` (the device stopped answering) and shutdown. A
keep-alive packet goes out whenever the host has been silent for ``keep_alive_period``, far
inside the device's 2 s. The link is reopened every ``reconnect_period`` after a loss; after a
reconnect stimulation stays off until a new program (another ``program_id``) arrives.

Layers (``layer``): ``low_level`` (default: each command's pulses written at its stamp, one
LowLevelChannelConfig per channel, the device fires on arrival; chosen by measurement, see the
README) and ``mid_level`` (the device runs a pattern at the period; an update whenever a
command changes it; the pulses keep the device's clock, up to one period from the stamps).
"""

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import serial
from science_mode_4.general.general_device_id import PacketGeneralGetDeviceId
from science_mode_4.general.general_stim_status import PacketGeneralGetStimStatus
from science_mode_4.general.general_version import PacketGeneralGetExtendedVersion
from science_mode_4.low_level.low_level_channel_config import PacketLowLevelChannelConfig
from science_mode_4.low_level.low_level_init import PacketLowLevelInit
from science_mode_4.low_level.low_level_stop import PacketLowLevelStop
from science_mode_4.low_level.low_level_types import LowLevelHighVoltageSource, LowLevelMode
from science_mode_4.mid_level.mid_level_current_data import PacketMidLevelGetCurrentData
from science_mode_4.mid_level.mid_level_init import PacketMidLevelInit
from science_mode_4.mid_level.mid_level_stop import PacketMidLevelStop
from science_mode_4.mid_level.mid_level_types import MidLevelChannelConfiguration
from science_mode_4.mid_level.mid_level_update import PacketMidLevelUpdate
from science_mode_4.protocol.commands import Commands
from science_mode_4.protocol.packet_number_generator import PacketNumberGenerator
from science_mode_4.protocol.types import Channel, Connector, ResultAndError

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.devices.protocol import (
    DEVICE_CHANNELS,
    MAX_CURRENT,
    MAX_POINT_DURATION,
    FrameReader,
    acknowledgement,
    biphasic_points,
    device_address,
    frame,
)

LAYERS = ("low_level", "mid_level")
#: (unit, low, high) of every BridgeOptions number.
OPTION_RANGES = {
    "watchdog_timeout": ("s", 0.01, 10.0),
    "max_lateness": ("s", 0.001, 1.0),
    "max_lead": ("s", 0.0, 2.0),
    "keep_alive_period": ("s", 0.05, 1.5),
    "ack_timeout": ("s", 0.01, 5.0),
    "reconnect_period": ("s", 0.05, 60.0),
}
FREQUENCY_RANGE = (1.0, 100.0)  # Hz
_POLL = 0.0005  # s, how often an acknowledgement awaited in turn is looked for
#: The device thread: idle, it looks at the device (acknowledgements, errors, keep-alive,
#: watchdog) at least every _LOOK; before a command it sleeps at most _CHUNK at a time and
#: spins the last _SPIN [s].
_LOOK = 0.02
_CHUNK = 0.002
_SPIN = 0.0005


@dataclass(frozen=True)
class BridgeOptions:
    """Timing of the bridge (ranges in :data:`OPTION_RANGES`)."""

    layer: str = "low_level"
    watchdog_timeout: float = 0.5
    max_lateness: float = 0.05
    max_lead: float = 0.5
    keep_alive_period: float = 0.5
    ack_timeout: float = 0.3
    reconnect_period: float = 1.0

    def __post_init__(self):
        if self.layer not in LAYERS:
            raise InvalidInputError(f"layer = {self.layer!r} is not one of {', '.join(LAYERS)}")
        for name, (unit, low, high) in OPTION_RANGES.items():
            object.__setattr__(self, name, check_range(name, getattr(self, name), low, high,
                                                       unit=unit))


def parse_channel_map(entries, calibration):
    """{command channel name: device channel 1-8} of entries "name=channel" (ROS string
    array); every name must be a calibration channel, every device channel used once."""
    mapping = {}
    for entry in entries:
        name, sep, number = str(entry).partition("=")
        name = name.strip()
        try:
            channel = int(number)
        except ValueError:
            channel = None
        if not sep or channel is None or channel not in DEVICE_CHANNELS:
            raise InvalidInputError(f"channel_map entry {entry!r}: 'name=channel' with a device "
                                    f"channel 1-8 is required")
        if name not in calibration.names:
            raise InvalidInputError(f"channel_map entry {entry!r}: the calibration has no channel "
                                    f"{name!r} ({', '.join(calibration.names)})")
        if name in mapping or channel in mapping.values():
            raise InvalidInputError(f"channel_map entry {entry!r}: {name!r} or device channel "
                                    f"{channel} appears twice")
        mapping[name] = channel
    if not mapping:
        raise InvalidInputError("channel_map is empty: map each calibration channel to a device "
                                "channel 1-8 ('biceps=1')")
    return mapping


@dataclass
class Command:
    """A stimulation command as the bridge takes it: ``stamp`` [s, wall clock] (0: none), the
    channels by name, pulse_width [s], current [A], frequency [Hz], the program's id, whether
    upstream sent its explicit zero (``off``)."""

    stamp: float
    channels: list
    pulse_width: list
    current: list
    frequency: float
    program_id: str = ""
    off: bool = False


class LinkLost(Exception):
    """The serial link failed or the device stopped answering."""


class ScienceModeBridge:
    """Drives one device (see the module docstring). ``start()`` opens the port and runs the
    device thread; ``submit(command)`` from any thread (InvalidInputError: refused, nothing sent,
    stimulation stopped); ``stop(reason)``; ``shutdown()`` (stop acknowledged, port closed).
    ``take_events()`` -> [(event, program_id, message)], ``take_sent()`` -> what reached the
    wire, ``diagnostics()`` -> {key: value}."""

    def __init__(self, port, calibration, channel_map, options=BridgeOptions(), clock=time.time):
        self.port, self.calibration, self.options, self.clock = port, calibration, options, clock
        self.channel_map = dict(channel_map)
        self._channels = {c.name: c for c in calibration.channels}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._queue = deque()  # Commands to send, by stamp
        self._events, self._sent = [], []
        self._serial = None
        self._reader = FrameReader()
        self._numbers = PacketNumberGenerator()
        self._outstanding = {}  # (ack command, number) -> time sent
        self._last_write = -math.inf
        self._last_command = None  # clock time of the last command accepted
        self._last_values = {name: 0.0 for name in self.channel_map}  # modulated q last sent
        self._initialised = False  # the layer is initialised on the device (stimulating)
        self._prepared = None  # (command, [(name, packet, frame)]): the next pulse, encoded
        self._pattern = {}  # mid level: device channel -> (current, width)
        self._stimulating = False
        self._blocked_program = None  # the program running when the link was lost
        self._program_id = ""
        self._stop_request = None
        self._running = False
        self._thread = None
        self.connected = False
        self.device_id = ""
        self.firmware = ""
        self.counters = {"pulses_sent": 0, "commands": 0, "refused": 0, "late": 0,
                         "device_errors": 0, "stops": 0, "reconnects": 0, "keep_alives": 0}
        self.last_error = ""

    # -- life cycle ---------------------------------------------------------------------------------
    def start(self):
        self._running = True
        self._try_connect()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="science-mode")
        self._thread.start()
        return self

    def shutdown(self, reason="shutdown", timeout=0.5):
        """Stop stimulation (device stop sent and acknowledged, within ``timeout``), then close
        the port. Returns whether the stop was acknowledged (or nothing was stimulating)."""
        self._running = False
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        acknowledged = True
        if self._serial is not None:
            try:
                acknowledged = self._stop_device(reason, timeout, force=True)
            except LinkLost as error:
                acknowledged = False
                self._event("device", f"device stop on {reason} not acknowledged: {error}")
            self._close()
        return acknowledged

    # -- input ----------------------------------------------------------------------------------------
    def submit(self, command):
        """Check ``command`` whole and queue it for its stamp (InvalidInputError: refused,
        nothing of it sent, stimulation stopped)."""
        now = self.clock()
        with self._lock:
            try:
                self._check(command, now)
            except InvalidInputError as error:
                self.counters["refused"] += 1
                self._event("refused", f"command refused: {error}", command.program_id)
                self._stop_request = self._stop_request or f"command refused: {error}"
                self._queue.clear()
                self._wake.set()
                raise
            self.counters["commands"] += 1
            self._last_command = now
            self._program_id = command.program_id
            for name, width, current in zip(command.channels, command.pulse_width,
                                            command.current):
                channel = self._channels[name]
                self._last_values[name] = channel.modulated(width, current)
            self._queue.append(command)
        self._wake.set()

    def _check(self, command, now):
        where = f"command of program {command.program_id or '(no id)'}"
        if not command.stamp:
            raise InvalidInputError(f"{where} has no stamp (header.stamp = 0): a pulse must say "
                                    f"when it is due")
        lateness = now - command.stamp
        if lateness > self.options.max_lateness:
            self.counters["late"] += 1
            raise InvalidInputError(f"{where} arrived {lateness:.3f} s after its stamp, beyond "
                                    f"max_lateness = {self.options.max_lateness:g} s")
        if -lateness > self.options.max_lead:
            raise InvalidInputError(f"{where} is stamped {-lateness:.3f} s ahead, beyond "
                                    f"max_lead = {self.options.max_lead:g} s")
        if not self.connected:
            raise InvalidInputError(f"{where}: the device is not connected ({self.port})")
        if self._blocked_program is not None and command.program_id == self._blocked_program:
            raise InvalidInputError(
                f"{where}: the link was lost during this program; stimulation stays off until "
                f"a new program arrives")
        if not len(command.channels) == len(command.pulse_width) == len(command.current):
            raise InvalidInputError(
                f"{where}: arrays differ in length (channels {len(command.channels)}, "
                f"pulse_width {len(command.pulse_width)}, current {len(command.current)})")
        low, high = FREQUENCY_RANGE
        if not (math.isfinite(command.frequency) and low <= command.frequency <= high):
            raise InvalidInputError(f"{where}: frequency = {command.frequency:g} Hz lies outside "
                                    f"[{low:g}, {high:g}] Hz")
        if self.options.layer == "mid_level":
            period_ms = 1000.0 / command.frequency
            if abs(period_ms - round(period_ms)) > 1e-6:
                raise InvalidInputError(f"{where}: frequency = {command.frequency:g} Hz has a "
                                        f"period of {period_ms:g} ms; the mid level takes whole ms")
        for name, width, current in zip(command.channels, command.pulse_width, command.current):
            if name not in self.channel_map:
                raise InvalidInputError(f"{where}: channel {name!r} is not in the channel map "
                                        f"({', '.join(self.channel_map)})")
            channel = self._channels[name]
            if not (math.isfinite(width) and math.isfinite(current)):
                raise InvalidInputError(f"{where}: channel {name!r} is not finite")
            max_width = min(channel.max_pulse_width, MAX_POINT_DURATION)
            max_current = min(channel.max_current, MAX_CURRENT)
            if not 0.0 <= width <= max_width * (1 + 1e-9):
                raise InvalidInputError(f"{where}: channel {name!r} pulse_width = {width:g} s lies "
                                        f"outside [0, {max_width:g}] s")
            if not 0.0 <= current <= max_current * (1 + 1e-9):
                raise InvalidInputError(f"{where}: channel {name!r} current = {current:g} A lies "
                                        f"outside [0, {max_current:g}] A")
            step = abs(channel.modulated(width, current) - self._last_values[name])
            if step > channel.max_step * (1 + 1e-9):
                raise InvalidInputError(f"{where}: channel {name!r} changes by {step:g} from the "
                                        f"last pulse, beyond max_step = {channel.max_step:g}")

    def stop(self, reason):
        """Stop stimulation (the device thread sends the stop and awaits its acknowledgement)."""
        with self._lock:
            self._queue.clear()
            self._stop_request = self._stop_request or reason
        self._wake.set()

    # -- output -------------------------------------------------------------------------------------
    def _event(self, event, message, program_id=None):
        self._events.append((event, self._program_id if program_id is None else program_id,
                             message))

    def take_events(self):
        with self._lock:
            events, self._events = self._events, []
        return events

    def take_sent(self):
        """[(time sent [s], program_id, {name: (pulse_width [s], current [A])}, layer)]: what was
        written to the device (quantised as encoded)."""
        with self._lock:
            sent, self._sent = self._sent, []
        return sent

    def diagnostics(self):
        return {"link": "connected" if self.connected else "lost", "port": self.port,
                "device_id": self.device_id, "firmware": self.firmware,
                "layer": self.options.layer, "stimulating": str(self._stimulating),
                "last_error": self.last_error,
                **{key: str(value) for key, value in self.counters.items()}}

    # -- the device thread ----------------------------------------------------------------------
    def _loop(self):
        while self._running:
            try:
                if self._serial is None:
                    self._wake.wait(self.options.reconnect_period)
                    self._wake.clear()
                    if self._running:
                        self._try_connect()
                    continue
                self._service()
            except LinkLost as error:
                self._lose(str(error))

    def _service(self):
        self._wake.clear()  # before the queue is read: a command submitted from now on wakes us
        now = self.clock()
        self._read()
        with self._lock:
            reason, self._stop_request = self._stop_request, None
            due = []
            while self._queue and self._queue[0].stamp <= now:
                due.append(self._queue.popleft())
            head = self._queue[0] if self._queue else None
            silent = (self._stimulating and self._last_command is not None
                      and now - self._last_command > self.options.watchdog_timeout)
        following = None if head is None else head.stamp
        if reason is not None:
            self._stop_device(reason, self.options.ack_timeout)
        elif silent:
            self._stop_device(f"watchdog: no command for {now - self._last_command:.3f} s "
                              f"(watchdog_timeout = {self.options.watchdog_timeout:g} s)",
                              self.options.ack_timeout)
        for command in due:
            self._apply(command)
        if head is not None and self.options.layer == "low_level" and (
                self._prepared is None or self._prepared[0] is not head):
            self._prepare(head)
        if self.clock() - self._last_write > self.options.keep_alive_period:
            self._keep_alive()
        self._check_outstanding()
        # idle: asleep until a command (or the next look at the device); a command pending:
        # sleeps of at most _CHUNK (a stop is seen within one), the last _SPIN spun, so that it
        # is written at its stamp (measured on busy cores: one Event.wait to the stamp overshot
        # by p99 5.7 ms, time.sleep by 0.8 ms, these sleeps and the spin by 0.9 ms)
        if following is None:
            self._wake.wait(_LOOK)
        else:
            wait = following - self.clock()
            if wait > _SPIN:
                time.sleep(min(wait - _SPIN, _CHUNK))

    def _apply(self, command):
        values = {name: (w, c) for name, w, c in zip(command.channels, command.pulse_width,
                                                     command.current)}
        active = {name: v for name, v in values.items() if v[0] > 0.0 and v[1] > 0.0}
        if command.off or not active:
            if self._stimulating:
                self._stop_device("all channels at zero" if not command.off else
                                  "the explicit zero command", self.options.ack_timeout)
            return
        if not self._initialised:
            self._initialise()
        sent = {}
        if self.options.layer == "low_level":
            if self._prepared is None or self._prepared[0] is not command:
                self._prepare(command)
            frames = self._prepared[1]
            self._prepared = None
            self._write_frames(frames)  # both channels in one write
            for name, packet, _ in frames:
                sent[name] = _encoded(packet.points)
                self.counters["pulses_sent"] += 1
        else:
            pattern = {self.channel_map[name]: _encoded(biphasic_points(w, c))
                       for name, (w, c) in active.items()}
            if pattern != self._pattern:
                configuration = [None] * 8
                for name, (width, current) in active.items():
                    configuration[self.channel_map[name] - 1] = MidLevelChannelConfiguration(
                        True, 0, int(round(1000.0 / command.frequency)),
                        biphasic_points(width, current))
                packet = PacketMidLevelUpdate()
                packet.channel_configuration = configuration
                self._write(packet, expect=True)
                self._pattern = pattern
                sent = {name: pattern[self.channel_map[name]] for name in active}
        self._stimulating = True
        if sent:
            with self._lock:
                self._sent.append((self.clock(), command.program_id, sent, self.options.layer))

    def _prepare(self, command):
        """Encode a low-level command's packets ahead of its stamp (about 0.3 ms a packet in
        Python: written at the stamp, they would make each pulse that much late), and
        initialise the layer if needed, while the command waits for its stamp."""
        frames = []
        for name, width, current in zip(command.channels, command.pulse_width, command.current):
            if command.off or not (width > 0.0 and current > 0.0):
                continue
            connector, channel = device_address(self.channel_map[name])
            packet = PacketLowLevelChannelConfig()
            packet.execute_stimulation = True
            packet.channel, packet.connector = Channel(channel), Connector(connector)
            packet.points = biphasic_points(width, current)
            packet.number = self._numbers.get_next_number()
            frames.append((name, packet, frame(packet)))
        self._prepared = (command, frames)
        if frames and not self._initialised:
            self._initialise()

    # -- protocol --------------------------------------------------------------------------------
    def _write_frames(self, frames):
        """Write encoded (name, packet, frame) in one write, each acknowledgement awaited."""
        try:
            self._serial.write(b"".join(data for _, _, data in frames))
        except (serial.SerialException, OSError) as error:
            raise LinkLost(f"writing to {self.port} failed: {error}") from None
        self._last_write = self.clock()
        for _, packet, _ in frames:
            self._outstanding[(int(packet.command) + 1, packet.number)] = self._last_write

    def _write(self, packet, expect=False):
        packet.number = self._numbers.get_next_number()
        data = frame(packet)
        try:
            self._serial.write(data)
        except (serial.SerialException, OSError) as error:
            raise LinkLost(f"writing to {self.port} failed: {error}") from None
        self._last_write = self.clock()
        if expect:
            self._outstanding[(int(packet.command) + 1, packet.number)] = self._last_write
        return packet.number

    def _read(self):
        try:
            waiting = self._serial.in_waiting
            data = self._serial.read(waiting) if waiting else b""
        except (serial.SerialException, OSError) as error:
            raise LinkLost(f"reading from {self.port} failed: {error}") from None
        acks = []
        for command, number, payload in self._reader.feed(data):
            ack = acknowledgement(command, number, payload)
            self._outstanding.pop((command, number), None)
            result = getattr(ack, "result", getattr(ack, "result_error", ResultAndError.NO_ERROR))
            if command in (Commands.GENERAL_ERROR, Commands.UNKNOWN_COMMAND) or (
                    isinstance(result, ResultAndError) and result != ResultAndError.NO_ERROR):
                self.counters["device_errors"] += 1
                self.last_error = f"{Commands(command).name}: {ResultAndError(result).name}"
                self._event("device", f"device error {self.last_error}: stopping")
                with self._lock:
                    self._queue.clear()
                    self._stop_request = self._stop_request or f"device error {self.last_error}"
            acks.append(ack)
        return acks

    def _request(self, packet, timeout):
        """Write ``packet`` and wait for its acknowledgement (LinkLost after ``timeout``)."""
        number = self._write(packet)
        wanted = (int(packet.command) + 1, number)
        deadline = self.clock() + timeout
        while self.clock() < deadline:
            for ack in self._read():
                if (int(ack.command), ack.number) == wanted:
                    return ack
            time.sleep(_POLL)
        raise LinkLost(f"the device stopped answering: no acknowledgement of "
                       f"{packet.command.name} within {timeout:g} s")

    def _check_outstanding(self):
        now = self.clock()
        for key, sent in list(self._outstanding.items()):
            if now - sent > self.options.ack_timeout:
                del self._outstanding[key]
                raise LinkLost(f"the device stopped answering: no acknowledgement of "
                               f"{Commands(key[0] - 1).name} within {self.options.ack_timeout:g} s")

    def _keep_alive(self):
        packet = (PacketMidLevelGetCurrentData() if self.options.layer == "mid_level"
                  and self._initialised else PacketGeneralGetStimStatus())
        self._write(packet, expect=True)
        self.counters["keep_alives"] += 1

    def _initialise(self):
        if self.options.layer == "low_level":
            packet = PacketLowLevelInit()
            packet.mode, packet.high_voltage_source = (LowLevelMode.NO_MEASUREMENT,
                                                       LowLevelHighVoltageSource.STANDARD)
        else:
            packet = PacketMidLevelInit()
            packet.do_stop_on_all_errors = True
        ack = self._request(packet, self.options.ack_timeout)
        if ack.result_error != ResultAndError.NO_ERROR:
            raise LinkLost(f"{packet.command.name} failed: {ack.result_error.name}")
        self._initialised, self._pattern = True, {}

    def _stop_device(self, reason, timeout, force=False):
        """The device's stop, acknowledged; every channel's last value back to zero (sent only
        when a layer is initialised, or always with ``force``: shutdown)."""
        with self._lock:
            self._queue.clear()
            self._last_values = {name: 0.0 for name in self.channel_map}
        if not (self._initialised or self._stimulating or force):
            return True
        packet = PacketLowLevelStop() if self.options.layer == "low_level" else PacketMidLevelStop()
        ack = self._request(packet, timeout)
        self._initialised = self._stimulating = False
        self._pattern = {}
        self.counters["stops"] += 1
        self._event("stopped", f"{reason}: device stop acknowledged "
                               f"({ack.result_error.name})")
        self._event("off", "every device channel off")
        return True

    def _try_connect(self):
        try:
            self._serial = serial.Serial(self.port, timeout=0, write_timeout=0.5)
            self._reader = FrameReader()
            self._outstanding.clear()
            self.device_id = self._request(PacketGeneralGetDeviceId(), 1.0).device_id
            self.firmware = self._request(PacketGeneralGetExtendedVersion(), 1.0).firmware_version
            status = self._request(PacketGeneralGetStimStatus(), 1.0).stim_status
            if status != 0:  # a layer left running: stop it
                self._initialised = True
                self._stimulating = True
                self._stop_device("connected to a device still initialised", 1.0)
        except (serial.SerialException, OSError, LinkLost) as error:
            self._close()
            self.last_error = f"connecting to {self.port}: {error}"
            return False
        self.connected = True
        if self.counters["reconnects"] or self.device_id:
            self._event("device", f"connected to {self.device_id} (firmware {self.firmware}) on "
                                  f"{self.port}")
        return True

    def _lose(self, reason):
        with self._lock:
            self._queue.clear()
            if self._stimulating:
                self._blocked_program = self._program_id
            self._last_values = {name: 0.0 for name in self.channel_map}
        self.last_error = reason
        self._initialised = self._stimulating = False
        self._pattern = {}
        self._close()
        self.counters["reconnects"] += 1
        self._event("device", f"link lost ({reason}); reconnecting every "
                              f"{self.options.reconnect_period:g} s; stimulation stays off until "
                              f"a new program")

    def _close(self):
        self.connected = False
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
        self._serial = None


def _encoded(points):
    """(pulse_width [s], current [A]) of the first phase as it goes on the wire."""
    first = points[0]
    return first.duration_in_micro_seconds * 1e-6, abs(first.current_in_milli_ampere) * 1e-3
