"""ScienceMode 4 on the wire, with the library ``science_mode_4``'s own code: frames (start/stop
bytes, stuffing, CRC: ``Protocol``), the host's packets (``PacketLowLevelChannelConfig``,
``PacketMidLevelUpdate``, ... encode themselves), the device's acknowledgements (decoded by the
library's ``PacketFactory``). What the library lacks is here: decoding the host's packets and
encoding acknowledgements (the device's side, for the emulator), and a frame finder that sees
the shortest frames and keeps the bytes after a packet: the library's
``Protocol.find_packet_in_buffer`` looks for the stop byte from 12 bytes after the start, so a
packet without payload (12 bytes: GetDeviceId, LowLevelStop, ...) is never found, and its
``PacketBuffer`` drops start + stop + 1 bytes, losing the next packet when garbage precedes one.
Validity (CRC) and unstuffing stay the library's (``is_valid_packet_data``,
``extract_packet_data``).

Device facts used (science_mode_4 0.0.23, HASOMED's smpt validity checks): channel points of
0..4095 us and -150..150 mA in steps of 0.5 mA; 4 channels on each of 2 connectors (device
channels 1-8 here); packet numbers of 6 bits; mid-level periods in ms.
"""

from dataclasses import dataclass

from science_mode_4.protocol.channel_point import ChannelPoint
from science_mode_4.protocol.commands import Commands
from science_mode_4.protocol.packet_factory import PacketFactory
from science_mode_4.protocol.protocol import Protocol

#: Device resolution and ranges (ChannelPoint.get_data's checks and encoding).
CURRENT_STEP = 0.5e-3  # A
MAX_CURRENT = 0.150  # A
WIDTH_STEP = 1e-6  # s
MAX_POINT_DURATION = 4095e-6  # s
DEVICE_CHANNELS = range(1, 9)  # 4 channels x 2 connectors


def device_address(channel):
    """(connector, channel on it) of device channel 1-8."""
    return (channel - 1) // 4, (channel - 1) % 4


def biphasic_points(width, current):
    """The library's channel points of one charge-balanced biphasic pulse: +current for width,
    then -current for width (width [s], current [A], quantised to the device's resolution)."""
    microseconds = int(round(width / WIDTH_STEP))
    milliamperes = round(current / CURRENT_STEP) * CURRENT_STEP * 1e3
    return [ChannelPoint(microseconds, milliamperes), ChannelPoint(microseconds, -milliamperes)]


def frame(packet):
    """The bytes of a packet (the library's framing)."""
    return Protocol.packet_to_bytes(packet)


class FrameReader:
    """Packets out of a byte stream: (command, number, payload) per complete frame, found and
    unstuffed by the library's Protocol; bytes of incomplete frames are kept."""

    def __init__(self):
        self.buffer = b""
        self.dropped = 0  # bytes skipped (not a valid frame)

    def feed(self, data):
        self.buffer += data
        packets = []
        while True:
            found = _find_frame(self.buffer)
            if found is None:
                if len(self.buffer) > 4096:  # garbage: keep the tail only
                    self.dropped += len(self.buffer) - 64
                    self.buffer = self.buffer[-64:]
                return packets
            start, stop = found
            self.dropped += start
            packets.append(Protocol.extract_packet_data(self.buffer[start:stop + 1]))
            self.buffer = self.buffer[stop + 1:]


#: The shortest frame: start, 4 stuffed length bytes, 4 stuffed CRC bytes, 2 bytes of command
#: and number, stop.
_SHORTEST_FRAME = 12


def _find_frame(buffer):
    """(start, stop) of the first valid frame in ``buffer``, or None."""
    start = 0
    while True:
        start = buffer.find(bytes([Protocol.START_BYTE, Protocol.STUFFING_BYTE]), start)
        if start == -1:
            return None
        stop = buffer.find(bytes([Protocol.STOP_BYTE]), start + _SHORTEST_FRAME - 1)
        while stop != -1:
            if Protocol.is_valid_packet_data(buffer[start:stop + 1]):
                return start, stop
            stop = buffer.find(bytes([Protocol.STOP_BYTE]), stop + 1)
        if buffer.find(bytes([Protocol.START_BYTE, Protocol.STUFFING_BYTE]), start + 1) == -1:
            return None  # an incomplete frame: wait for more bytes
        start += 1


_FACTORY = PacketFactory()


def acknowledgement(command, number, payload):
    """The library's decoded acknowledgement packet (PacketLowLevelChannelConfigAck, ...)."""
    return _FACTORY.create_packet_with_data(command, number, payload)


# -- the device's side (the emulator) ----------------------------------------------------------
@dataclass(frozen=True)
class Point:
    """One channel point as the device reads it: duration [s], current [A]."""

    duration: float
    current: float


def decode_points(data, count):
    points = []
    for k in range(count):
        value = int.from_bytes(data[4 * k:4 * k + 4], "big")
        duration = (value >> 20) & 0xFFF
        code = (value >> 10) & 0x3FF
        points.append(Point(duration * WIDTH_STEP, (code - 300) / 2.0 * 1e-3))
    return points


@dataclass(frozen=True)
class ChannelConfig:
    """A decoded LowLevelChannelConfig: device channel 1-8, execute flag, points."""

    channel: int
    execute: bool
    points: tuple


def decode_channel_config(payload):
    head = payload[0]
    count, connector = (head & 0x0F) + 1, (head >> 4) & 0x1
    channel, execute = (head >> 5) & 0x3, bool(head >> 7)
    return ChannelConfig(connector * 4 + channel + 1, execute,
                         tuple(decode_points(payload[1:], count)))


@dataclass(frozen=True)
class MidLevelChannel:
    """A decoded mid-level channel configuration: device channel, period [s], ramp, points."""

    channel: int
    period: float
    ramp: int
    points: tuple


def decode_mid_level_update(payload):
    active = payload[0]
    channels, index = [], 1
    for x in range(8):
        if not (active >> x) & 1:
            continue
        head = payload[index]
        ramp, count = head & 0x0F, (head >> 4) + 1
        word = payload[index + 2] | (payload[index + 1] << 8)  # bytes 1, 2 swapped on the wire
        factor = 4 if word & 1 else 2
        period = (word >> 1) / factor * 1e-3
        points = tuple(decode_points(payload[index + 3:], count))
        channels.append(MidLevelChannel(x + 1, period, ramp, points))
        index += 3 + 4 * count
    return channels


class Reply:
    """An acknowledgement to send (duck-typed for Protocol.packet_to_bytes; deliberately not a
    subclass of the library's Packet, whose PacketFactory registers every subclass)."""

    def __init__(self, command, number, data):
        self.command, self.number, self._data = int(command), number, bytes(data)

    def get_data(self):
        return self._data


ACK_OF = {Commands.GET_DEVICE_ID: Commands.GET_DEVICE_ID_ACK,
          Commands.GET_EXTENDED_VERSION: Commands.GET_EXTENDED_VERSION_ACK,
          Commands.GET_STIM_STATUS: Commands.GET_STIM_STATUS_ACK,
          Commands.RESET: Commands.RESET_ACK,
          Commands.LOW_LEVEL_INIT: Commands.LOW_LEVEL_INIT_ACK,
          Commands.LOW_LEVEL_CHANNEL_CONFIG: Commands.LOW_LEVEL_CHANNEL_CONFIG_ACK,
          Commands.LOW_LEVEL_STOP: Commands.LOW_LEVEL_STOP_ACK,
          Commands.MID_LEVEL_INIT: Commands.MID_LEVEL_INIT_ACK,
          Commands.MID_LEVEL_UPDATE: Commands.MID_LEVEL_UPDATE_ACK,
          Commands.MID_LEVEL_STOP: Commands.MID_LEVEL_STOP_ACK,
          Commands.MID_LEVEL_GET_CURRENT_DATA: Commands.MID_LEVEL_GET_CURRENT_DATA_ACK}
