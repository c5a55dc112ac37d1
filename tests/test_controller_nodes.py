"""Launch-free integration tests of the controller-facing outputs: JointTrajectory and
ImpedanceTrajectory from motor_program, StimulationCommand from fes_stimulation (timing, stop,
stale program, watchdog, refusals), and the plant driven by stimulation."""

import contextlib
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
from elbow_motor_program_interfaces.msg import (
    ImpedanceTrajectory,
    MotorProgram,
    StimulationCommand,
    StimulationStatus,
)
from elbow_motor_program_interfaces.srv import PlanMovement
from rclpy.parameter import Parameter
from ros_helpers import call, spin_until, spinning
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from elbow_motor_program import MovementRequest
from elbow_motor_program.core.arrays import multiarray_to_matrix, stamp_seconds
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.names import (
    HEARTBEAT_TOPIC,
    IMPEDANCE_TOPIC,
    JOINT_STATES_TOPIC,
    JOINT_TRAJECTORY_TOPIC,
    PLAN_SERVICE,
    PROGRAM_TOPIC,
    STIMULATION_STOP_SERVICE,
    STIMULATION_TOPIC,
)
from elbow_motor_program.core.execution.plant import PlantSimulator, execute_program
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.outputs.trajectory import states_of
from elbow_motor_program.core.outputs.stimulation import StimulationOptions, load_calibration
from elbow_motor_program.ros.conversions import program_message, time_message
from elbow_motor_program.ros.fes_stimulation_node import FesStimulationNode
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.ros.qos import EXECUTION_QOS, PROGRAM_QOS
from elbow_motor_program.testing import spinning_in_background

D = math.radians
CALIBRATION = str(Path(__file__).resolve().parents[1] / "config" / "fes_calibration.yaml")
PERIOD = 1.0 / StimulationOptions.frequency
#: Round trip through real DDS and two real-time nodes, the pulses sent PUBLISH_LEAD ahead of
#: their stamps and applied by the plant at their stamps. Without the lead each pulse acted at its
#: arrival and latency and executor delays added up to 1-5.7 deg. Source of the bound: the
#: issue's 0.5 deg of the round trip (tests/test_controller_outputs.py, 0.15 deg for Fig. 2)
#: plus the plant's 1 ms step quantising pulse instants against its tick.
PUBLISH_LEAD = 0.02
LIVE_ROUND_TRIP_DEG = 0.5
#: A finite hold in these tests (the default holds until told otherwise), so a program ends in
#: its ramp to zero.
HOLD = 0.5


def _stamp_ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def test_executed_program_comes_as_joint_trajectory_and_impedance(ros_context):
    server = MotorProgramNode(context=ros_context, parameter_overrides=[
        Parameter("trajectory_point_spacing", value=0.01)])
    probe = rclpy.create_node("probe", context=ros_context)
    trajectories, impedances, programs, beats = [], [], [], []
    probe.create_subscription(JointTrajectory, JOINT_TRAJECTORY_TOPIC, trajectories.append,
                              EXECUTION_QOS)
    probe.create_subscription(ImpedanceTrajectory, IMPEDANCE_TOPIC, impedances.append,
                              EXECUTION_QOS)
    probe.create_subscription(MotorProgram, PROGRAM_TOPIC, programs.append, PROGRAM_QOS)
    probe.create_subscription(Header, HEARTBEAT_TOPIC, beats.append, 10)
    client = probe.create_client(PlanMovement, PLAN_SERVICE)
    with spinning(ros_context, server, probe, threads=1) as executor:
        response = call(executor, client, PlanMovement.Request(
            p0=D(80), pf=D(116), p_h=1.0, duration=0.25, execute=True))
        assert response.success
        assert spin_until(executor, lambda: trajectories and impedances and programs and beats)
    trajectory, impedance, program = trajectories[0], impedances[0], programs[0]
    assert trajectory.header.stamp == program.header.stamp == impedance.header.stamp
    assert list(trajectory.joint_names) == ["elbow"] and impedance.joint_name == "elbow"
    times = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in trajectory.points]
    assert len(times) == 26 and times[-1] == pytest.approx(0.25) and np.allclose(np.diff(times), 0.01)
    prediction = dict(zip(response.prediction_names, multiarray_to_matrix(
        response.prediction, rows=len(response.prediction_names))))
    t = multiarray_to_matrix(response.commands, rows=3)[0]
    on_grid = [j for j, time in enumerate(times) if np.abs(t - time).min() < 1e-9]
    for j in on_grid:
        k = int(np.argmin(np.abs(t - times[j])))
        assert trajectory.points[j].positions[0] == pytest.approx(prediction["theta"][k], abs=1e-9)
        assert trajectory.points[j].velocities[0] == pytest.approx(prediction["theta_dot"][k],
                                                                   abs=1e-9)
    point = trajectory.points[5]
    assert len(point.accelerations) == len(point.effort) == 1
    assert point.effort[0] == pytest.approx(0.1 * point.accelerations[0])
    assert np.allclose(impedance.damping, 0.03 * np.asarray(impedance.stiffness))
    assert len(impedance.time_from_start) == 26 and impedance.inertia == 0.1
    assert impedance.model_hash == program.model_hash


class Stimulation:
    """The fes_stimulation node and a probe publishing programs and heartbeats."""

    def __init__(self, context, overrides=()):
        self.node = FesStimulationNode(context=context, parameter_overrides=[
            Parameter("calibration_file", value=CALIBRATION), Parameter("armed", value=True),
            Parameter("hold_after_end", value=HOLD), *overrides])
        self.probe = rclpy.create_node("probe", context=context)
        self.commands, self.arrivals = [], []
        self._commands = self.probe.create_subscription(StimulationCommand, STIMULATION_TOPIC,
                                                        self._on_command, 100)
        self.program = self.probe.create_publisher(MotorProgram, PROGRAM_TOPIC, PROGRAM_QOS)
        self.heartbeat = self.probe.create_publisher(Header, HEARTBEAT_TOPIC, 10)
        self.stop = self.probe.create_client(Trigger, STIMULATION_STOP_SERVICE)

    @contextlib.contextmanager
    def spinning(self, context, *others):
        """The node (and each of ``others``) on an executor of its own in the background, the
        probe on the test's executor (yielded): on one shared executor a loaded suite delayed
        the node's program callback by up to 0.4 s."""
        with contextlib.ExitStack() as stack:
            for node in (self.node, *others):
                stack.enter_context(spinning_in_background(context, node))
            yield stack.enter_context(spinning(context, self.probe, threads=1))

    def _on_command(self, message):
        self.commands.append(message)
        self.arrivals.append(self.probe.get_clock().now().nanoseconds)

    def ready(self, executor):
        """Until DDS has matched the probe's program publisher and command subscription with
        the node (the graph alone knew of them up to 0.5 s earlier in a loaded suite, and a
        program then arrived after its t = 0)."""
        assert spin_until(executor, lambda: self.program.get_subscription_count() >= 1
                          and self._commands.get_publisher_count() >= 1)

    def until(self, executor, condition, timeout=10.0, beat=True):
        """Spin (sending heartbeats every few spins if ``beat``) until ``condition()``."""
        def check():
            if beat:
                self.heartbeat.publish(Header())
            return condition()
        return spin_until(executor, check, timeout, step=0.01)


@pytest.fixture
def stimulation(ros_context):
    harness = Stimulation(ros_context)
    with harness.spinning(ros_context) as harness.executor:
        yield harness


@pytest.fixture(scope="module")
def fig2(planner):
    return planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))


def _zeroed(commands):
    return commands and commands[-1].state == StimulationCommand.RAMPING_DOWN and not any(
        commands[-1].pulse_width)


def test_stimulation_follows_a_program_at_40_hz_aligned_on_its_start(stimulation, fig2):
    s = stimulation
    s.ready(s.executor)
    # 0.5 s ahead: room for the conversion in a loaded suite (a program that arrives converted
    # after its t = 0 starts from its arrival, and its first pulse is not at t = 0)
    start_ns = s.node.get_clock().now().nanoseconds + 500_000_000
    s.program.publish(program_message(fig2, "elbow", start_ns))
    assert s.until(s.executor, lambda: _zeroed(s.commands), timeout=10)
    stamps = np.array([_stamp_ns(c.header.stamp) for c in s.commands])
    assert stamps[0] == start_ns  # the first pulse at the program's t = 0
    assert np.all(np.abs(np.diff(stamps) - PERIOD * 1e9) <= 1)  # k / frequency exactly
    states = [c.state for c in s.commands]
    assert states[:10] == [StimulationCommand.RUNNING] * 10
    assert states.count(StimulationCommand.HOLDING) == round(HOLD / PERIOD)  # hold_after_end
    calibration = load_calibration(CALIBRATION)
    for command in s.commands:
        assert list(command.channels) == ["biceps", "triceps"] and command.frequency == 40.0
        for i, channel in enumerate(calibration.channels):
            assert 0.0 <= command.pulse_width[i] <= channel.max_pulse_width
            assert 0.0 <= command.current[i] <= channel.max_current
    widths = np.array([c.pulse_width for c in s.commands])
    assert np.all(np.abs(np.diff(widths, axis=0)) <= 200e-6 * (1 + 1e-9))  # max_step
    # sent on time: the arrivals follow the stamps (the node's own lateness, measured)
    lateness = np.array(s.node.lateness)
    assert np.median(lateness) < PERIOD / 2, lateness


#: Lateness of any pulse while a replan converts: half of max_lateness (0.1 s). A replan of the
#: closed loop's size (0.5 s on the default grid) converts in about 10-20 ms on the node's
#: executor; a 1.5 s one delayed the pulses by 65-87 ms (the README says so).
CONVERSION_LATENESS = 0.05


def test_a_replan_is_spliced_in_without_a_gap(stimulation, planner):
    s = stimulation
    long = planner.plan(MovementRequest(D(60), D(120), 0.8, 1.0), verify=False)
    k = len(long.t) // 2  # 0.5 s into the program: the splice, about 0.4 s after the replan
    replan = planner.plan(MovementRequest.from_state(states_of(long)[:, k], D(118), 0.8, 0.5),
                          verify=False)
    s.ready(s.executor)
    # 0.6 s ahead: a conversion took up to 0.48 s on an overloaded machine (a program converted
    # after its t = 0 starts from its arrival, off the grid the test checks)
    start_ns = s.node.get_clock().now().nanoseconds + 600_000_000
    splice_ns = start_ns + round(long.t[k] * 1e9)
    s.program.publish(program_message(long, "elbow", start_ns))
    assert s.until(s.executor, lambda: len(s.commands) >= 4)  # 0.1 s into it
    s.program.publish(program_message(replan, "elbow", splice_ns))
    assert s.until(s.executor, lambda: len(s.commands) >= round((0.5 + 0.5) / PERIOD) + 5,
                   timeout=15)
    assert not s.node.refusals
    stamps = np.array([_stamp_ns(c.header.stamp) for c in s.commands])
    assert splice_ns in stamps  # the replan's first pulse at its t = 0
    gaps = np.diff(stamps)
    assert gaps.max() <= 1.5 * PERIOD * 1e9 and gaps.min() >= 0.5 * PERIOD * 1e9  # no doublet
    replan_end = splice_ns + round(replan.t[-1] * 1e9)
    assert {c.state for c, stamp in zip(s.commands, stamps) if stamp < replan_end} == {
        StimulationCommand.RUNNING}
    assert max(s.node.lateness) < CONVERSION_LATENESS, max(s.node.lateness)


def test_a_continuation_of_a_replaced_program_is_not_stimulated(stimulation, planner):
    """A replan that continues program A (``supersedes``) after another source's program B
    came in between is refused, and B's pulses go on (the plant does the same); one that
    continues B is spliced in."""
    s = stimulation
    first = planner.plan(MovementRequest(D(60), D(100), 1.0, 1.0), verify=False)
    other = planner.plan(MovementRequest(D(60), D(90), 1.0, 1.0), verify=False)
    k = len(other.t) // 2
    replan = planner.plan(MovementRequest.from_state(states_of(other)[:, k], D(95), 1.0, 0.5),
                          verify=False)
    s.ready(s.executor)
    start_ns = s.node.get_clock().now().nanoseconds + 800_000_000  # room for two conversions
    a = program_message(first, "elbow", start_ns)
    b = program_message(other, "elbow", start_ns + 100_000_000)
    s.program.publish(a)
    s.program.publish(b)
    splice_ns = start_ns + 100_000_000 + round(other.t[k] * 1e9)
    stale = program_message(replan, "elbow", splice_ns)
    stale.supersedes = a.program_id
    s.program.publish(stale)
    assert s.until(s.executor, lambda: s.node.refusals)
    assert f"continues program {a.program_id!r}" in s.node.refusals[0]
    assert b.program_id in s.node.refusals[0]
    fresh = program_message(replan, "elbow", splice_ns)
    fresh.supersedes = b.program_id
    s.program.publish(fresh)
    assert s.until(s.executor, lambda: len(s.commands) >= round((0.6 + 0.5) / PERIOD) + 5,
                   timeout=15)
    assert len(s.node.refusals) == 1
    stamps = [_stamp_ns(c.header.stamp) for c in s.commands]
    assert splice_ns in stamps  # the continuation of B starts at its t = 0
    events = [(status.event, status.program_id) for status in s.node.statuses]
    assert (StimulationStatus.STARTED, fresh.program_id) in events
    assert (StimulationStatus.STOPPED, b.program_id) not in events  # no ramp for the refusal
    # a stop of the closed loop is stimulated whatever it continues (the stimulation must stop)
    stop = program_message(replan, "elbow", s.node.get_clock().now().nanoseconds + 100_000_000,
                           purpose=MotorProgram.STOP)
    stop.supersedes = a.program_id
    s.program.publish(stop)
    assert s.until(s.executor, lambda: (StimulationStatus.STARTED, stop.program_id) in [
        (status.event, status.program_id) for status in s.node.statuses]
        or len(s.node.refusals) > 1)
    # (converted and checked as any program: refused, if at all, for its pulses, not for this)
    assert not any("continues program" in r for r in s.node.refusals[1:]), s.node.refusals


def test_stop_service_ramps_every_channel_to_zero(stimulation, fig2):
    s = stimulation
    s.ready(s.executor)
    s.program.publish(program_message(fig2, "elbow", s.node.get_clock().now().nanoseconds))
    assert s.until(s.executor, lambda: len(s.commands) >= 3)
    response = call(s.executor, s.stop, Trigger.Request())
    assert response.success
    assert s.until(s.executor, lambda: _zeroed(s.commands))
    ramp = [c for c in s.commands if c.state == StimulationCommand.RAMPING_DOWN]
    assert "stop requested" in ramp[0].message
    duration = (_stamp_ns(ramp[-1].header.stamp) - _stamp_ns(ramp[0].header.stamp)) * 1e-9
    assert duration <= StimulationOptions.ramp_down_time
    assert not any(ramp[-1].current)


def test_stale_program_is_refused_and_nothing_is_stimulated(stimulation, fig2):
    s = stimulation
    s.ready(s.executor)
    stale = program_message(fig2, "elbow", s.node.get_clock().now().nanoseconds - 2_000_000_000)
    s.program.publish(stale)
    assert s.until(s.executor, lambda: s.node.refusals)
    assert "stale" in s.node.refusals[0]
    spin_until(s.executor, lambda: s.commands, timeout=0.3)  # nothing is expected to come
    assert not s.commands


def test_watchdog_ramps_down_when_upstream_falls_silent(stimulation, fig2):
    s = stimulation
    s.ready(s.executor)
    published_ns = s.probe.get_clock().now().nanoseconds  # the program is the last sign of life
    s.program.publish(program_message(fig2, "elbow", published_ns))
    assert s.until(s.executor, lambda: _zeroed(s.commands), beat=False)
    ramp = [c for c in s.commands if c.state == StimulationCommand.RAMPING_DOWN]
    assert "watchdog" in ramp[0].message
    silence = (_stamp_ns(ramp[0].header.stamp) - published_ns) * 1e-9
    assert StimulationOptions.watchdog_timeout <= silence <= StimulationOptions.watchdog_timeout + 2 * PERIOD


def test_hold_updates_of_the_closed_loop_are_not_stimulated(ros_context, fig2):
    """After a movement the closed loop sends hold updates (purpose HOLD, about 100 a second):
    the final posture's pulses go on unchanged (the stimulated limb holds on its own), none is
    converted, refused or started, and they feed the watchdog (no heartbeat here)."""
    harness = Stimulation(ros_context, [Parameter("hold_after_end", value=0.0)])
    with harness.spinning(ros_context) as executor:
        harness.ready(executor)
        harness.program.publish(program_message(fig2, "elbow",
                                                harness.node.get_clock().now().nanoseconds))
        holding = lambda: [c for c in harness.commands if c.state == StimulationCommand.HOLDING]  # noqa: E731
        assert harness.until(executor, lambda: len(holding()) >= 2)
        before = len(holding())
        update = planner_hold(fig2)
        deadline = harness.node.get_clock().now().nanoseconds + 1_000_000_000  # 2 watchdogs
        while harness.node.get_clock().now().nanoseconds < deadline:
            update.header.stamp = time_message(harness.node.get_clock().now().nanoseconds)
            harness.program.publish(update)
            spin_until(executor, lambda: False, timeout=0.01, step=0.005)
        assert harness.node.holds_ignored >= 20
    held = holding()[before - 1:]
    assert len(held) >= 30  # 1 s at 40 Hz, nothing but the hold
    assert all(c.state == StimulationCommand.HOLDING for c in harness.commands[-30:])
    assert all(list(c.pulse_width) == list(held[0].pulse_width) for c in held)
    assert len(harness.node.conversion_times) == 1 and not harness.node.refusals
    assert [s.event for s in harness.node.statuses].count(StimulationStatus.STARTED) == 1


def planner_hold(program):
    """A hold update as the closed loop sends one: the final posture for 0.1 s, purpose HOLD."""
    message = program_message(program, "elbow", 0, purpose=MotorProgram.HOLD)
    count = 5
    for name in ("beta", "n", "theta", "theta_dot", "a_f", "a_e", "c"):
        setattr(message, name, [getattr(message, name)[-1]] * count)
    message.t = [0.025 * k for k in range(count)]
    return message


def test_a_program_without_a_start_stamp_is_refused(stimulation, fig2):
    s = stimulation
    s.ready(s.executor)
    s.program.publish(program_message(fig2, "elbow", 0))
    assert s.until(s.executor, lambda: s.node.refusals)
    assert "no start stamp" in s.node.refusals[0]
    spin_until(s.executor, lambda: s.commands, timeout=0.3)  # nothing is expected to come
    assert not s.commands


def test_a_program_converting_across_a_stop_is_dropped(stimulation, planner):
    """A stop while a program converts (off the pulse executor): the program never starts."""
    s = stimulation
    long = planner.plan(MovementRequest(D(80), D(110), 1.0, 4.0), verify=False)  # ~0.3 s to convert
    s.ready(s.executor)
    s.program.publish(program_message(long, "elbow",
                                      s.node.get_clock().now().nanoseconds + 500_000_000))
    assert call(s.executor, s.stop, Trigger.Request()).success
    assert s.until(s.executor, lambda: s.node.refusals, timeout=10)
    assert "a stop came during its conversion" in s.node.refusals[0], s.node.refusals
    spin_until(s.executor, lambda: s.commands, timeout=0.8)  # past its start
    assert not s.commands


def test_program_beyond_the_limits_is_refused_whole(ros_context, fig2):
    harness = Stimulation(ros_context, [Parameter("calibration.biceps.max_pulse_width",
                                                  value=150e-6),
                                        Parameter("calibration.biceps.max_step", value=140e-6)])
    with harness.spinning(ros_context) as executor:
        harness.ready(executor)
        harness.program.publish(program_message(fig2, "elbow",
                                                harness.node.get_clock().now().nanoseconds))
        assert harness.until(executor, lambda: harness.node.refusals)
        assert "biceps" in harness.node.refusals[0]
        spin_until(executor, lambda: harness.commands, timeout=0.3)
        assert not harness.commands


def test_pulses_go_out_publish_lead_before_their_stamps(ros_context, fig2):
    harness = Stimulation(ros_context, [Parameter("publish_lead", value=PUBLISH_LEAD),
                                        Parameter("drive_design", value="period_mean")])
    with harness.spinning(ros_context) as executor:
        harness.ready(executor)
        start_ns = harness.node.get_clock().now().nanoseconds + 200_000_000
        harness.program.publish(program_message(fig2, "elbow", start_ns))
        assert harness.until(executor, lambda: len(harness.commands) >= 10)
    stamps = np.array([_stamp_ns(c.header.stamp) for c in harness.commands])
    assert stamps[0] == start_ns and np.all(np.abs(np.diff(stamps) - PERIOD * 1e9) <= 1)
    ahead = (stamps - np.array(harness.arrivals[:len(stamps)])) * 1e-9
    # received ahead of the stamp by the lead less the transport and executor delays
    assert np.median(ahead) > PUBLISH_LEAD / 2 and ahead.max() <= PUBLISH_LEAD + 1e-3, ahead


@pytest.mark.parametrize("name, value, match", [
    ("drive_design", "smooth", "drive_design = 'smooth' is not one of"),
    ("publish_lead", 0.03, r"publish_lead = 0.03 s must lie in \[0, 0.025\) s")])
def test_bad_timing_or_design_stops_the_node_at_start(ros_context, name, value, match):
    with pytest.raises(InvalidInputError, match=match):
        FesStimulationNode(context=ros_context, parameter_overrides=[
            Parameter("calibration_file", value=CALIBRATION), Parameter(name, value=value)])


@pytest.mark.parametrize("field, value", [("threshold", 400e-6), ("muscle", "deltoid"),
                                          ("max_current", -1.0)])
def test_bad_calibration_stops_the_node_at_start(ros_context, field, value):
    with pytest.raises(InvalidInputError, match=field):
        FesStimulationNode(context=ros_context, parameter_overrides=[
            Parameter("calibration_file", value=CALIBRATION),
            Parameter(f"calibration.biceps.{field}", value=value)])


#: Of the pulses of the live round trip, the share that may be sent after their stamp (beyond
#: publish_lead) or taken by the plant after their instant (beyond its stimulation_lag) on a
#: loaded host: the chain's timing, judged apart from its accuracy (accuracy is judged when
#: the timing held).
LATE_SHARE = 0.25


def _replayed(commands, sent, start, params, duration):
    """theta [rad] per ms of the plant driven by ``commands`` each from max(stamp, sent) (s,
    relative to ``start``): what the stimulated plant must do with the pulses as they were
    sent, whatever its own delays. Each is set ahead for its instant, as the plant node does."""
    calibration = load_calibration(CALIBRATION)
    plant = PlantSimulator(params, theta=D(80), muscles="stimulated")
    for command, s in zip(commands, sent):
        plant.set_drives(*calibration.drives(list(command.channels), list(command.pulse_width),
                                             list(command.current)),
                         timeout=1.5 / command.frequency,
                         at=max(stamp_seconds(command.header.stamp), s) - start)
    theta = [plant.state.theta]
    for _ in range(int(round(duration / plant.options.step))):
        plant.step()
        theta.append(plant.state.theta)
    return np.array(theta)


@pytest.mark.realtime
def test_plant_with_stimulated_muscles_follows_the_stimulation(ros_context, fig2):
    """The round trip live: program -> fes_stimulation -> spinal_plant(muscles=stimulated), the
    plant in a process of its own as it ships. The plant applies each pulse at its stamp, or
    when it was sent if later, whatever its own delays within stimulation_lag: the limb matches
    the pulses as sent; when every pulse was sent before its stamp, it follows the plan."""
    harness = Stimulation(ros_context, [Parameter("publish_lead", value=PUBLISH_LEAD)])
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_context.get_domain_id()))
    process = subprocess.Popen(
        [sys.executable, "-m", "elbow_motor_program.ros.spinal_plant_node", "--ros-args", "-p",
         "muscles:=stimulated", "-p", f"calibration_file:={CALIBRATION}", "-p",
         f"initial_position:={D(80)!r}"], env=env, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)
    joint_states, sent, diagnostics = [], {}, []
    harness.probe.create_subscription(JointState, JOINT_STATES_TOPIC, joint_states.append, 500)
    harness.probe.create_subscription(  # when each pulse left fes_stimulation (DDS source time)
        StimulationCommand, STIMULATION_TOPIC,
        lambda m, info: sent.setdefault(_stamp_ns(m.header.stamp), info["source_timestamp"]), 100)
    harness.probe.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    wanted = 10 + round(0.3 / PERIOD)
    try:
        with harness.spinning(ros_context) as executor:
            harness.ready(executor)
            assert spin_until(executor, lambda: joint_states and harness.probe.count_subscribers(
                STIMULATION_TOPIC) >= 2, timeout=30.0)
            harness.program.publish(program_message(fig2, "elbow",
                                                    harness.node.get_clock().now().nanoseconds))
            assert harness.until(executor, lambda: len(harness.commands) >= wanted and all(
                _stamp_ns(c.header.stamp) in sent for c in harness.commands[:wanted]))
            end = stamp_seconds(harness.commands[0].header.stamp) + 0.55
            # the plant's states up to the window's end (they come stimulation_lag late), and
            # its counters as they were after it
            assert harness.until(executor, lambda: stamp_seconds(
                joint_states[-1].header.stamp) > end and diagnostics and stamp_seconds(
                    diagnostics[-1].header.stamp) > end, timeout=10.0)
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=20)
    counters = {v.key: v.value for v in diagnostics[-1].status[0].values}
    commands = harness.commands[:wanted]
    start = stamp_seconds(commands[0].header.stamp)
    t = np.array([stamp_seconds(m.header.stamp) for m in joint_states]) - start
    theta = np.array([m.position[0] for m in joint_states])
    window = (t >= 0.0) & (t <= 0.55)
    # 110 joint states at 200 Hz; a plant late on busy cores publishes fewer (45 seen in CI)
    assert window.sum() > 20, window.sum()
    sent_at = [1e-9 * sent[_stamp_ns(c.header.stamp)] for c in commands]
    late_sent = sum(s > stamp_seconds(c.header.stamp) + 1e-4 for c, s in zip(commands, sent_at))
    late_taken = int(counters["late_pulses"])

    def error_against(reference):
        return math.degrees(np.abs(theta[window] - np.interp(
            t[window], np.arange(len(reference)) * 1e-3, reference)).max())
    as_sent = error_against(_replayed(commands, sent_at, start, ModelParameters(), 0.55))
    planned = error_against(execute_program(fig2.commands(), fig2.parameters,
                                            duration=0.55)["theta"])
    print(f"live round trip: {planned:.3f} deg from the plan, {as_sent:.3f} deg from the pulses "
          f"as sent, over {window.sum()} joint states; {late_sent} of {len(commands)} pulses sent "
          f"after their stamp; {late_taken} taken by the plant after their instant")
    assert int(counters["rejected_messages"]) == 0
    assert late_sent + late_taken <= LATE_SHARE * len(commands)
    if late_taken == 0:
        assert as_sent < LIVE_ROUND_TRIP_DEG
        if late_sent == 0:
            assert planned < LIVE_ROUND_TRIP_DEG


def test_time_message_round_trip():
    assert _stamp_ns(time_message(1_500_000_123)) == 1_500_000_123


def test_yaml_lists_every_parameter_and_loads(ros_context):
    import yaml
    config = Path(CALIBRATION).parent / "fes_stimulation.yaml"
    values = yaml.safe_load(config.read_text())["fes_stimulation"]["ros__parameters"]
    node = FesStimulationNode(context=ros_context, cli_args=[
        "--ros-args", "--params-file", str(config), "-p", f"calibration_file:={CALIBRATION}"])
    try:
        declared = {name for name in node.list_parameters([], 0).names
                    if not name.startswith("calibration.")} - {"use_sim_time",
                                                               "start_type_description_service"}
        assert set(values) == declared
        assert node.get_parameter("frequency").value == values["frequency"]
        assert node.get_parameter("calibration.biceps.muscle").value == "flexor"
    finally:
        node.destroy_node()
