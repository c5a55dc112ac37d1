"""The ScienceMode 4 bridge against the P24 emulator, ROS-free: what reaches the wire (every
pulse's current and width equal to the command within the device's resolution, never above the
limits), a stop on each stop path, refusals that send nothing, recovery after a disconnect with
stimulation off until a new program, a keep-alive that never lapses."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from science_mode_4.low_level.low_level_channel_config import PacketLowLevelChannelConfig
from science_mode_4.mid_level.mid_level_types import MidLevelChannelConfiguration
from science_mode_4.mid_level.mid_level_update import PacketMidLevelUpdate
from science_mode_4.protocol.commands import Commands
from science_mode_4.protocol.types import Channel, Connector

from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.outputs.stimulation import load_calibration
from elbow_motor_program.devices.emulator import P24Emulator
from elbow_motor_program.devices.protocol import (
    CURRENT_STEP,
    WIDTH_STEP,
    FrameReader,
    biphasic_points,
    decode_channel_config,
    decode_mid_level_update,
    frame,
)
from elbow_motor_program.devices.science_mode import (
    BridgeOptions,
    Command,
    ScienceModeBridge,
    parse_channel_map,
)
from elbow_motor_program.testing import wait_for
from process_helpers import SleepProbe

CALIBRATION = "config/fes_calibration.yaml"
MAP = ["biceps=1", "triceps=6"]
PERIOD = 0.025


@pytest.fixture(scope="module")
def calibration():
    return load_calibration(CALIBRATION)


@pytest.fixture
def emulator(tmp_path):
    with P24Emulator(link=str(tmp_path / "p24")) as emulator:
        yield emulator


def _bridge(emulator, calibration, **options):
    bridge = ScienceModeBridge(emulator.port, calibration, parse_channel_map(MAP, calibration),
                               BridgeOptions(**options)).start()
    assert bridge.connected, bridge.last_error
    return bridge


#: _ramp submits each pulse this long before its stamp (within the bridge's max_lead): a test
#: thread stalled on busy cores (95 ms seen in CI) must not make a command late.
RAMP_AHEAD = 0.1  # s


def _ramp(bridge, count, program_id="a" * 32, start=None, width=lambda k: 120e-6 + 2e-6 * k):
    """Submit ``count`` pulses 25 ms apart, each RAMP_AHEAD before its stamp, and return (the
    stamps) once the last one is due."""
    start = time.time() + 0.05 if start is None else start
    stamps = []
    for k in range(count):
        stamp = start + k * PERIOD
        time.sleep(max(0.0, stamp - RAMP_AHEAD - time.time()))
        bridge.submit(Command(stamp, ["biceps", "triceps"], [width(k), 130.3e-6],
                              [0.0301, 0.035], 40.0, program_id))
        stamps.append(stamp)
    time.sleep(max(0.0, stamps[-1] - time.time()))
    return stamps


def test_the_decoder_reads_what_the_library_encodes():
    packet = PacketLowLevelChannelConfig()
    packet.execute_stimulation, packet.channel, packet.connector = True, Channel.WHITE, Connector.GREEN
    packet.points = biphasic_points(321e-6, 0.0425)
    packet.number = 7
    ((command, number, payload),) = FrameReader().feed(b"\x00\x17" + frame(packet))
    config = decode_channel_config(payload)
    assert (command, number, config.channel, config.execute) == (
        Commands.LOW_LEVEL_CHANNEL_CONFIG, 7, 8, True)
    assert config.points[0].duration == pytest.approx(321e-6)
    assert config.points[0].current == pytest.approx(0.0425)
    assert config.points[1].current == pytest.approx(-0.0425)
    update = PacketMidLevelUpdate()
    update.channel_configuration = [None, MidLevelChannelConfiguration(
        True, 3, 25, biphasic_points(200e-6, 0.02))]
    update.number = 8
    ((_, _, payload),) = FrameReader().feed(frame(update))
    (channel,) = decode_mid_level_update(payload)
    assert (channel.channel, channel.period, channel.ramp) == (2, 0.025, 3)


def test_every_pulse_on_the_wire_equals_its_command(emulator, calibration):
    bridge = _bridge(emulator, calibration)
    stamps = _ramp(bridge, 30)
    assert wait_for(lambda: len(emulator.pulses) >= 60, 5.0)
    pulses = emulator.pulses
    biceps = [p for p in pulses if p.channel == 1]
    triceps = [p for p in pulses if p.channel == 6]
    assert len(biceps) == len(triceps) == 30
    for k, pulse in enumerate(biceps):
        assert abs(pulse.width - (120e-6 + 2e-6 * k)) <= WIDTH_STEP / 2 + 1e-12
        assert abs(pulse.current - 0.0301) <= CURRENT_STEP / 2 + 1e-12
    assert all(abs(p.width - 130.3e-6) <= WIDTH_STEP / 2 for p in triceps)
    for pulse in pulses:  # never above the calibration's limits
        assert pulse.width <= 400e-6 and pulse.current <= 0.040
    lateness = np.array([p.time for p in biceps]) - np.array(stamps)
    print(f"wire lateness behind the stamps: p50 {1e3 * np.median(lateness):.2f} ms, "
          f"max {1e3 * lateness.max():.2f} ms")
    assert np.all(lateness > -0.002)  # never before its stamp (within the clock's read)
    sent = []  # the bridge records a pulse just after writing it: the last may still come
    assert wait_for(lambda: sent.extend(bridge.take_sent()) or len(sent) >= 30, 2.0), len(sent)
    assert len(sent) == 30 and sent[0][2]["biceps"] == pytest.approx((120e-6, 0.030), abs=1e-9)
    assert bridge.shutdown()
    assert emulator.stops and not emulator.lapses


@pytest.mark.parametrize("command, match", [
    (Command(1.0, ["biceps"], [1e-4], [0.03], 40.0), "after its stamp"),
    (Command(0.0, ["biceps"], [1e-4], [0.03], 40.0), "no stamp"),
    (Command(None, ["deltoid"], [1e-4], [0.03], 40.0), "not in the channel map"),
    (Command(None, ["biceps"], [5e-4], [0.03], 40.0), r"pulse_width = 0.0005 s lies outside \[0, 0.0004\] s"),
    (Command(None, ["biceps"], [1e-4], [0.05], 40.0), r"current = 0.05 A lies outside \[0, 0.04\] A"),
    (Command(None, ["biceps"], [3e-4], [0.03], 40.0), "beyond max_step"),
    (Command(None, ["biceps"], [1e-4], [math.nan], 40.0), "not finite"),
    (Command(None, ["biceps", "triceps"], [1e-4], [0.03], 40.0), "differ in length"),
    (Command(None, ["biceps"], [1e-4], [0.03], 250.0), r"frequency = 250 Hz"),
])
def test_bad_commands_are_refused_whole_and_nothing_is_sent(emulator, calibration, command, match):
    bridge = _bridge(emulator, calibration)
    if command.stamp is None:
        command.stamp = time.time() + 0.01
    with pytest.raises(InvalidInputError, match=match):
        bridge.submit(command)
    time.sleep(0.05)
    assert not emulator.pulses
    assert [e[0] for e in bridge.take_events() if e[0] != "device"] == ["refused"]
    _ramp(bridge, 2)  # still running: the next good command goes out
    assert wait_for(lambda: len(emulator.pulses) == 4, 2.0)
    bridge.shutdown()


def _stop_after(emulator, bridge, action, match):
    _ramp(bridge, 6)
    assert wait_for(lambda: len(emulator.pulses) >= 12, 2.0)
    action()
    assert wait_for(lambda: emulator.stops, 2.0), "no device stop on the wire"
    count = len(emulator.pulses)
    time.sleep(0.1)
    assert len(emulator.pulses) == count  # nothing after the stop
    events = bridge.take_events()
    stopped = [message for event, _, message in events if event == "stopped"]
    assert stopped and match in stopped[0] and "acknowledged" in stopped[0], events


def test_a_stop_on_every_stop_path(tmp_path, calibration):
    paths = {
        "stop": lambda b, e: b.stop("stop requested"),
        "watchdog": lambda b, e: None,  # upstream falls silent
        "zero": lambda b, e: b.submit(Command(time.time() + 0.01, ["biceps", "triceps"], [0, 0],
                                              [0, 0], 40.0, "a" * 32, off=True)),
        "refusal": lambda b, e: pytest.raises(InvalidInputError, b.submit, Command(
            time.time() + 0.01, ["biceps"], [9e-4], [0.03], 40.0)),
        "device error": lambda b, e: (e.inject_error(Commands.LOW_LEVEL_CHANNEL_CONFIG),
                                      _ramp(b, 1, start=time.time() + 0.02)),
    }
    matches = {"stop": "stop requested", "watchdog": "watchdog", "zero": "explicit zero",
               "refusal": "command refused", "device error": "device error"}
    for name, action in paths.items():
        with P24Emulator(link=str(tmp_path / f"p24_{name.replace(' ', '_')}")) as emulator:
            bridge = _bridge(emulator, calibration)
            _stop_after(emulator, bridge, lambda a=action, b=bridge, e=emulator: a(b, e),
                        matches[name])
            bridge.shutdown()
    with P24Emulator(link=str(tmp_path / "p24_shutdown")) as emulator:  # shutdown
        bridge = _bridge(emulator, calibration)
        _ramp(bridge, 4)
        assert wait_for(lambda: len(emulator.pulses) >= 8, 2.0)
        assert bridge.shutdown() and emulator.stops


def test_silence_disconnect_and_reconnect_keep_stimulation_off_until_a_new_program(
        emulator, calibration):
    bridge = _bridge(emulator, calibration, reconnect_period=0.1, ack_timeout=0.1)
    _ramp(bridge, 4, program_id="1" * 32)
    assert wait_for(lambda: len(emulator.pulses) >= 8, 2.0)
    emulator.disconnect()
    assert wait_for(lambda: not bridge.connected, 2.0)
    emulator.reconnect()
    assert wait_for(lambda: bridge.connected, 3.0), bridge.last_error
    before = len(emulator.pulses)
    with pytest.raises(InvalidInputError, match="stays off until a new program"):
        _ramp(bridge, 1, program_id="1" * 32)
    time.sleep(0.05)
    assert len(emulator.pulses) == before
    _ramp(bridge, 3, program_id="2" * 32)  # a new program: stimulation again
    assert wait_for(lambda: len(emulator.pulses) == before + 6, 2.0)
    emulator.silent = True  # the device stops answering
    _ramp(bridge, 1, program_id="2" * 32)
    assert wait_for(lambda: not bridge.connected, 2.0)
    # the bridge's thread records the event just after it drops the link (seen on two busy
    # cores: the event not yet there when the test looked)
    events = []
    assert wait_for(lambda: events.extend(bridge.take_events()) or any(
        "stopped answering" in m for e, _, m in events if e == "device"), 2.0), events
    bridge.shutdown()


def test_the_keep_alive_never_lapses_while_stimulating(emulator, calibration):
    """Pulses 1.5 s apart (longer than a keep-alive period, within the 2 s device timeout, the
    watchdog relaxed): the bridge fills the silences, the device never times out."""
    bridge = _bridge(emulator, calibration, watchdog_timeout=5.0, max_lead=2.0)
    start = time.time() + 0.05
    for k in range(3):
        stamp = start + 1.5 * k
        time.sleep(max(0.0, stamp - 0.01 - time.time()))
        bridge.submit(Command(stamp, ["biceps"], [150e-6], [0.03], 1.0, "k" * 32))
    time.sleep(2.5)  # past the device's timeout after the last pulse
    assert len([p for p in emulator.pulses if p.channel == 1]) == 3
    assert not emulator.lapses and bridge.counters["keep_alives"] >= 6
    bridge.shutdown()


#: The bridge's timing on the wire against the commands' stamps at 40 Hz, both channels: the
#: 99th percentile of the lateness over 8 s of pulses, as the emulator (a process of its own,
#: as a device is) receives them, beyond the 99th percentile of a naive reference measured in
#: the same run (a process that sleeps until each stamp: tests/process_helpers.SleepProbe),
#: so that a host that stalls every process (seen in CI: 95 ms) is not counted as the
#: bridge's. The bridge's thread sleeps up to 2 ms, then polls every 0.5 ms until a stamp;
#: measured with both cores busy: p99 5-7 ms, once 15.7 ms; the reference 3-4 ms.
WIRE_LATENESS_P99 = 0.010  # s, beyond the reference's p99
TIMING_SECONDS = 8.0
#: The commands are submitted this far ahead of their stamps (within max_lead), so that this
#: test's own thread, late on busy cores, never makes a command late.
SUBMIT_AHEAD = 0.2  # s


@pytest.mark.realtime
def test_pulses_reach_the_wire_at_their_stamps(tmp_path, calibration):
    link, record = tmp_path / "p24", tmp_path / "pulses.jsonl"
    device = subprocess.Popen([sys.executable, "-m", "elbow_motor_program.devices.emulator",
                               "--link", str(link), "--record", str(record)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert "P24 emulator on" in device.stdout.readline()
        bridge = ScienceModeBridge(str(link), calibration, parse_channel_map(MAP, calibration),
                                   # the emulator's answers are not timed here: on busy cores
                                   # they come late, which is no lost link
                                   BridgeOptions(watchdog_timeout=1.0, ack_timeout=2.0)).start()
        assert bridge.connected, bridge.last_error
        count = int(TIMING_SECONDS / PERIOD)
        start = time.time() + SUBMIT_AHEAD + 0.05
        stamps = start + PERIOD * np.arange(count)
        reference = SleepProbe(start, PERIOD, count)
        for k, stamp in enumerate(stamps):
            time.sleep(max(0.0, stamp - SUBMIT_AHEAD - time.time()))
            bridge.submit(Command(stamp, ["biceps", "triceps"], [150e-6 + 1e-6 * (k % 20), 130e-6],
                                  [0.03, 0.035], 40.0, "t" * 32))
        time.sleep(max(0.0, stamps[-1] + 0.1 - time.time()))
        written = bridge.take_sent()
        assert bridge.shutdown()
    finally:
        device.send_signal(signal.SIGINT)
        device.communicate(timeout=10)
    pulses = [json.loads(line) for line in record.read_text().splitlines()]
    lateness = []
    for channel in (1, 6):
        times = np.array([p["time"] for p in pulses if p["channel"] == channel])
        assert len(times) == count
        lateness.append(times - stamps)
    lateness = np.concatenate(lateness)
    p50, p99 = np.percentile(lateness, [50, 99])
    writes = np.array([sent[0] for sent in written]) - stamps
    host = reference.lateness()
    host_p99 = float(np.percentile(host, 99))
    print(f"wire lateness behind the stamps, {len(lateness)} pulses: p50 {1e3 * p50:.2f} ms, "
          f"p99 {1e3 * p99:.2f} ms, max {1e3 * lateness.max():.2f} ms (the bridge's writes: "
          f"p50 {1e3 * np.median(writes):.2f} ms, p99 {1e3 * np.percentile(writes, 99):.2f} ms); "
          f"the naive reference's wake-ups: p99 {1e3 * host_p99:.2f} ms, max "
          f"{1e3 * host.max():.2f} ms; load average {os.getloadavg()[0]:.1f}")
    assert p99 < WIRE_LATENESS_P99 + host_p99, f"p99 {1e3 * p99:.2f} ms"


def test_the_mid_level_runs_the_pattern_on_the_device_clock(emulator, calibration):
    bridge = _bridge(emulator, calibration, layer="mid_level")
    _ramp(bridge, 12, width=lambda k: 150e-6)  # one pattern: a single update
    assert wait_for(lambda: len([p for p in emulator.pulses if p.channel == 1]) >= 10, 2.0)
    updates = [p for p in emulator.packets if p[1] == "MID_LEVEL_UPDATE"]
    assert len(updates) == 1
    assert all(abs(p.width - 150e-6) < 1e-9 for p in emulator.pulses if p.channel == 1)
    assert bridge.shutdown() and emulator.stops[-1][1] == "MID_LEVEL_STOP"
