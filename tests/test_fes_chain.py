"""The FES chain end to end through real DDS: program -> fes_stimulation -> fes_device -> the P24
emulator's wire; the executables' --help and their stop on SIGINT (the explicit zero, the
device's stop acknowledged)."""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from elbow_motor_program_interfaces.msg import MotorProgram, StimulationCommand, StimulationStatus
from rclpy.parameter import Parameter
from ros_helpers import spin_until, spinning
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from std_srvs.srv import SetBool

from elbow_motor_program import MovementRequest
from elbow_motor_program.core.names import (
    DEVICE_SENT_TOPIC,
    HEARTBEAT_TOPIC,
    JOINT_STATES_TOPIC,
    PROGRAM_TOPIC,
    STIMULATION_ARM_SERVICE,
    STIMULATION_STATUS_TOPIC,
    STIMULATION_TOPIC,
)
from elbow_motor_program.devices.emulator import P24Emulator
from elbow_motor_program.devices.protocol import CURRENT_STEP, WIDTH_STEP
from elbow_motor_program.ros.conversions import program_message
from elbow_motor_program.ros.fes_device_node import FesDeviceNode
from elbow_motor_program.ros.fes_stimulation_node import FesStimulationNode
from elbow_motor_program.ros.qos import PROGRAM_QOS, STATUS_QOS
from ros_helpers import call

from elbow_motor_program.testing import next_domain, wait_for

D = math.radians
REPO = Path(__file__).resolve().parents[1]
CALIBRATION = str(REPO / "config" / "fes_calibration.yaml")
LEAD = 0.02  # publish_lead: the bridge writes each pulse at its stamp


@pytest.fixture(scope="module")
def fig2(planner):
    return planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))


def test_program_to_wire_through_both_nodes(ros_context, tmp_path, fig2):
    with P24Emulator(link=str(tmp_path / "p24")) as emulator:
        stimulation = FesStimulationNode(context=ros_context, parameter_overrides=[
            Parameter("calibration_file", value=CALIBRATION),
            Parameter("publish_lead", value=LEAD)])
        device = FesDeviceNode(context=ros_context, parameter_overrides=[
            Parameter("port", value=emulator.port), Parameter("calibration_file", value=CALIBRATION),
            Parameter("channel_map", value=["biceps=1", "triceps=2"])])
        probe = rclpy.create_node("probe", context=ros_context)
        commands, sent, statuses = [], [], []
        probe.create_subscription(StimulationCommand, STIMULATION_TOPIC, commands.append, 100)
        probe.create_subscription(StimulationCommand, DEVICE_SENT_TOPIC, sent.append, 100)
        probe.create_subscription(StimulationStatus, STIMULATION_STATUS_TOPIC, statuses.append,
                                  STATUS_QOS)
        program = probe.create_publisher(MotorProgram, PROGRAM_TOPIC, PROGRAM_QOS)
        heartbeat = probe.create_publisher(Header, HEARTBEAT_TOPIC, 10)
        arm = probe.create_client(SetBool, STIMULATION_ARM_SERVICE)
        with spinning(ros_context, stimulation, device, probe, threads=1) as executor:
            # matched by DDS, not only in the graph (a program would arrive late)
            assert spin_until(executor, lambda: program.get_subscription_count() >= 1
                              and probe.count_subscribers(STIMULATION_TOPIC) >= 2)
            # not armed: the program is refused, nothing reaches the wire
            program.publish(program_message(fig2, "elbow", probe.get_clock().now().nanoseconds
                                            + 100_000_000))
            assert spin_until(executor, lambda: stimulation.refusals)
            assert "not armed" in stimulation.refusals[0] and not emulator.pulses
            assert call(executor, arm, SetBool.Request(data=True)).success
            start = probe.get_clock().now().nanoseconds + 200_000_000
            program.publish(program_message(fig2, "elbow", start, program_id="c" * 32))

            def holding():
                heartbeat.publish(Header())
                return len([c for c in commands if c.state == StimulationCommand.HOLDING]) >= 8
            assert spin_until(executor, holding, timeout=10.0, step=0.01)
            assert call(executor, arm, SetBool.Request(data=False)).success  # disarm: ramp, zero
            assert spin_until(executor, lambda: emulator.stops, timeout=5.0)
            assert spin_until(executor, lambda: any(s.event == StimulationStatus.OFF
                                                    for s in statuses))
        events = [s.event for s in statuses]
        assert StimulationStatus.STARTED in events and StimulationStatus.ENDED in events
        assert all(s.program_id == "c" * 32 for s in statuses
                   if s.event in (StimulationStatus.STARTED, StimulationStatus.ENDED))
        # every nonzero command reached the wire, equal within the device's resolution
        nonzero = [c for c in commands if c.program_id == "c" * 32 and any(c.pulse_width)]
        biceps = [p for p in emulator.pulses if p.channel == 1]
        assert len(biceps) == len([c for c in nonzero if c.pulse_width[0] > 0])
        for command, pulse in zip([c for c in nonzero if c.pulse_width[0] > 0], biceps):
            assert abs(pulse.width - command.pulse_width[0]) <= WIDTH_STEP / 2 + 1e-12
            assert abs(pulse.current - command.current[0]) <= CURRENT_STEP / 2 + 1e-12
        assert all(p.width <= 400e-6 and p.current <= 0.040 for p in emulator.pulses)
        stamps = np.array([c.header.stamp.sec + 1e-9 * c.header.stamp.nanosec
                           for c in nonzero if c.pulse_width[0] > 0])
        lateness = np.array([p.time for p in biceps]) - stamps
        print(f"program -> wire: {len(biceps)} biceps pulses, lateness behind the stamps p50 "
              f"{1e3 * np.median(lateness):.2f} ms, p99 {1e3 * np.percentile(lateness, 99):.2f} ms")
        assert sent and not emulator.lapses


#: How near Pf the stimulated limb of the fixture's smoke test must come [deg]; the round
#: trip's accuracy is measured in tests/test_controller_nodes.py (LIVE_ROUND_TRIP_DEG). Then
#: the hold is judged HOLD_JUDGED seconds later: within FES_HELD deg of Pf and peak-to-peak
#: over its last 0.5 s (before the stimulated hold: it drifted to 90-158 deg with the device
#: on a loaded host; the hold's own accuracy is tests/test_stimulated_hold.py's).
FES_REACHED = 5.0
HOLD_JUDGED = 3.0
FES_HELD = 1.0


@pytest.mark.parametrize("fes_chain_device", [False, True], ids=["plant", "plant+device"])
def test_the_fes_chain_fixture_moves_the_stimulated_limb(ros_context, fes_chain, spin, fig2):
    """The plugin's fes_chain: a program moves the plant's joint through stimulation alone (its
    muscles driven by the pulses), and with the device the pulses reach the emulator's wire."""
    probe = rclpy.create_node("probe", context=ros_context)
    states = []
    probe.create_subscription(JointState, JOINT_STATES_TOPIC, states.append, 100)
    program = probe.create_publisher(MotorProgram, PROGRAM_TOPIC, PROGRAM_QOS)
    heartbeat = probe.create_publisher(Header, HEARTBEAT_TOPIC, 10)
    spin(probe)
    assert wait_for(lambda: states and program.get_subscription_count() >= 1
                    and (fes_chain.device is None or fes_chain.device.bridge.connected), 20.0)
    program.publish(program_message(fig2, "elbow", probe.get_clock().now().nanoseconds
                                    + 300_000_000))

    def there():  # the joint came near Pf (stimulation alone: 111-115 deg seen on two busy,
        # slow cores)
        heartbeat.publish(Header())
        return any(abs(m.position[0] - D(116)) < D(FES_REACHED) for m in states[-200:]) and (
            fes_chain.emulator is None or len(fes_chain.emulator.pulses) >= 20)
    assert wait_for(there, 10.0), f"joint at {math.degrees(states[-1].position[0]):.1f} deg"
    reached = states[-1].header.stamp.sec + 1e-9 * states[-1].header.stamp.nanosec

    def held():  # then the hold, balanced on the measured angle, for HOLD_JUDGED seconds
        heartbeat.publish(Header())
        return states[-1].header.stamp.sec + 1e-9 * states[-1].header.stamp.nanosec > (
            reached + HOLD_JUDGED)
    assert wait_for(held, 2 * HOLD_JUDGED + 10.0)
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in states])
    tail = np.degrees([m.position[0] for m in states])[stamps > stamps[-1] - 0.5]  # last 0.5 s
    lateness = np.array(fes_chain.stimulation.lateness)
    print(f"stimulated hold: {tail.mean():.2f} deg, peak-to-peak {np.ptp(tail):.3f} deg over "
          f"{tail.size} joint states of its last 0.5 s, {HOLD_JUDGED:g} s after reaching Pf; "
          f"pulses sent behind their due instant p99 {1e3 * np.percentile(lateness, 99):.1f} ms, "
          f"max {1e3 * lateness.max():.1f} ms; {fes_chain.plant.late_pulses} taken late by the "
          f"plant")
    assert abs(tail.mean() - 116.0) < FES_HELD and np.ptp(tail) < FES_HELD
    assert fes_chain.plant.rejected_messages == 0 and not fes_chain.stimulation.refusals


def _wait_line(process, text, timeout=20.0):
    deadline = time.monotonic() + timeout
    lines = []
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"{text!r} not seen: {''.join(lines)[-2000:]}")


@pytest.mark.parametrize("exe", ["fes_stimulation", "fes_device"])
def test_help_prints_usage_and_starts_nothing(exe):
    result = subprocess.run([sys.executable, "-m", f"elbow_motor_program.ros.{exe}_node", "--help"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "usage" in result.stdout and "ros-args" in result.stdout


def test_sigint_ends_fes_device_with_the_device_stop_acknowledged(tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()))
    with P24Emulator(link=str(tmp_path / "p24")) as emulator:
        process = subprocess.Popen(
            [sys.executable, "-m", "elbow_motor_program.ros.fes_device_node", "--ros-args", "-p",
             f"port:={emulator.port}", "-p", f"calibration_file:={CALIBRATION}"], env=env,
            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        try:
            _wait_line(process, "ready:")
            # the first keep-alive (0.5 s after connecting): the node is created and spinning
            # (a signal during creation would skip before_shutdown)
            assert wait_for(lambda: any(p[1] == "GET_STIM_STATUS" for p in emulator.packets[3:]),
                            10.0)
            emulator_packets = len(emulator.packets)
            process.send_signal(signal.SIGINT)
            lines = _wait_line(process, "port closed")
            assert process.wait(timeout=10) == 0
            assert emulator.stops and len(emulator.packets) > emulator_packets
            assert any("device stop acknowledged, port closed" in line for line in lines)
        finally:
            if process.poll() is None:
                process.kill()


def test_sigint_mid_program_ends_fes_stimulation_with_the_explicit_zero(ros_context, fig2):
    """Ctrl-C on the executable while it stimulates: the ramp as far as the stop allows, then
    the explicit zero command (state OFF, every channel 0), sent before the process ends."""
    domain = ros_context.get_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    process = subprocess.Popen(
        [sys.executable, "-m", "elbow_motor_program.ros.fes_stimulation_node", "--ros-args", "-p",
         f"calibration_file:={CALIBRATION}", "-p", "armed:=true", "-p", "watchdog_timeout:=10.0"],
        env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    probe = rclpy.create_node("probe", context=ros_context)
    commands = []
    probe.create_subscription(StimulationCommand, STIMULATION_TOPIC, commands.append, 100)
    program = probe.create_publisher(MotorProgram, PROGRAM_TOPIC, PROGRAM_QOS)
    try:
        with spinning(ros_context, probe, threads=1) as executor:
            assert spin_until(executor, lambda: program.get_subscription_count() >= 1
                              and probe.count_publishers(STIMULATION_TOPIC) >= 1, timeout=30)
            program.publish(program_message(fig2, "elbow", probe.get_clock().now().nanoseconds
                                            + 300_000_000))
            assert spin_until(executor, lambda: len(commands) >= 4, timeout=10)
            process.send_signal(signal.SIGINT)
            assert spin_until(executor, lambda: commands[-1].state == StimulationCommand.OFF,
                              timeout=5)
        assert process.wait(timeout=10) == 0
    finally:
        if process.poll() is None:
            process.kill()
    last = commands[-1]
    assert not any(last.pulse_width) and not any(last.current) and len(last.channels) == 2
    ramp = [c for c in commands if c.state == StimulationCommand.RAMPING_DOWN]
    assert ramp and "shutting down" in ramp[0].message
