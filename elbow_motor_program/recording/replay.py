"""Offline replay: a recorded run re-executed in the plant simulator (no ROS).

Live replay (republishing a bag on ROS topics) is the ROS layer's
:mod:`elbow_motor_program.ros.bag_player_node`; both are reached through ``elbow-motor-program replay``.

Offline (``--offline``): the recorded run is re-executed in
:class:`~elbow_motor_program.core.execution.plant.PlantSimulator` with the parameters the
``spinal_plant`` node had (its snapshot on ``/recorder/parameters``, then the changes on
``/parameter_events``) and compared with the recorded ``/joint_states`` and
``/spinal_plant/state``. Plant time is the joint-state stamps' time. The simulation starts at rest
at a joint sample shortly before the first input. Every input (programs, descending commands,
external torques, parameter changes) takes effect on an integration step near its reception
(reception times are mapped onto the stamps by interpolation); which step exactly the bag does not
hold, since the plant takes an input on the step its own clock is in when the callback runs. So
each input, in order, is put on the step, among those within the ticks around its reception and
nearest first (then those of the ticks up to :data:`LATE_SEARCH` later, for a callback that a busy
CPU delayed), that
reproduces the recorded joint states up to the next input to :data:`EXACT` (each try re-runs the
simulation from the start, about 4 us per simulated step). Programs need no search: the plant
reports on ``~/status`` (PlantStatus) the joint-state stamp of each accepted program's t = 0, and
which programs it refused; the re-execution starts them there (bags without status reports fall
back to the search). An input the plant refuses (a malformed or non-finite one, a program from
another posture) is refused in the re-execution too and changes nothing, as in the node. With the
same parameters the run is then reproduced to rounding error; the largest differences are
reported. The integration step is assumed fixed during the run. """

from dataclasses import dataclass, field, replace
import itertools
import math

import numpy as np

from elbow_motor_program.recording.bag import BagReader
from elbow_motor_program.recording.decoding import parameter_value
from elbow_motor_program.core.errors import InvalidInputError, LogError
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS, ModelParameters
from elbow_motor_program.core.execution.plant import (COMMAND_TIMEOUT, OPTION_PARAMETERS, PlantOptions,
                                                      PlantSimulator)
from elbow_motor_program.core.arrays import program_commands
from elbow_motor_program.core.names import (COMMAND_TOPIC, JOINT_NAME, JOINT_STATES_TOPIC,
                                            PARAMETER_EVENTS_TOPIC, PARAMETERS_TOPIC, PLANT_NODE,
                                            PROGRAM_TOPIC, STATE_TOPIC, STATUS_TOPIC, TORQUE_TOPIC,
                                            node_name)

#: An input step that reproduces the recording to this much (rad, rad/s, N*m) is the plant's.
EXACT = 1e-9
#: Joint velocity below which the plant counts as at rest before the first input [rad/s].
REST_VELOCITY = 1e-6
_SEARCH_MARGIN = 2  # steps tried beyond the ticks that bracket a program's reception
#: If none of those reproduces an input: the ticks up to this much later are tried [s]. On a
#: loaded 2-core host a plant's callback ran 25 ms and more after the reception.
LATE_SEARCH = 0.25
_TAIL = 0.1  # s: a program's search window extends this far beyond its end


@dataclass
class _Input:
    log_time: int  # ns
    kind: str  # "program", "command", "torque" or "parameters"
    value: object
    start: float = None  # a program's t = 0 as the plant reported it [s of simulated time]


@dataclass(frozen=True)
class ProgramReplay:
    """One re-executed program: reception [s from the bag's start], its start on the plant's
    clock relative to the reception [s], samples compared, largest |theta difference| [rad]."""

    received: float
    start_offset: float
    samples: int
    max_theta_error: float


@dataclass(frozen=True)
class OfflineReport:
    """Result of :func:`replay_offline`; ``max_errors`` maps a signal to its largest
    |recorded - re-executed| (SI units): theta, theta_dot, torque from /joint_states and the
    rows of /spinal_plant/state (prefixed ``state.``). ``first_unmatched``: (kind, reception
    [s from the bag's start]) of the first input no step reproduced, or None. ``rejected``:
    {kind: count} of the inputs the re-executed plant refused, as the node does (malformed,
    non-finite, a program from another posture); ``programs`` lists the executed ones."""

    programs: list
    inputs: dict
    samples: int
    parameters_source: str
    max_errors: dict
    first_unmatched: tuple = None
    rejected: dict = field(default_factory=dict)

    @property
    def max_theta_error(self):
        return self.max_errors["theta"]


class _Recording:
    """The plant's inputs and outputs in a bag."""

    def __init__(self, reader):
        self.path = reader.path
        joint, self.states, self.inputs, self.snapshot = [], [], [], None
        self.program_starts = []  # per program the plant reported on: t = 0 stamp [ns] or None
        executed = refused = 0
        topics = [PROGRAM_TOPIC, JOINT_STATES_TOPIC, STATE_TOPIC, COMMAND_TOPIC, TORQUE_TOPIC,
                  PARAMETERS_TOPIC, PARAMETER_EVENTS_TOPIC, STATUS_TOPIC]
        for message in reader.messages(topics):
            decoded = reader.decode(message)
            topic, log_time = message.topic, message.log_time
            if topic == JOINT_STATES_TOPIC and JOINT_NAME in decoded.name:
                i = list(decoded.name).index(JOINT_NAME)
                stamp = decoded.header.stamp.sec * 1_000_000_000 + decoded.header.stamp.nanosec
                joint.append((log_time, stamp, decoded.position[i], decoded.velocity[i],
                              decoded.effort[i]))
            elif topic == STATE_TOPIC:
                names = decoded.layout.dim[0].label.split(",") if decoded.layout.dim else []
                if len(names) == len(decoded.data):
                    self.states.append((log_time, dict(zip(names, map(float, decoded.data)))))
            elif topic == PROGRAM_TOPIC:
                program = program_commands(decoded)
                self.inputs.append(_Input(log_time, "program", program))
            elif topic == COMMAND_TOPIC and len(decoded.data) == 2:
                self.inputs.append(_Input(log_time, "command", tuple(map(float, decoded.data))))
            elif topic == TORQUE_TOPIC:
                self.inputs.append(_Input(log_time, "torque", float(decoded.data)))
            elif topic == STATUS_TOPIC:  # each program accepted (its t = 0) or refused, in order
                if decoded.programs_executed > executed:
                    stamp = decoded.start_stamp
                    self.program_starts.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
                elif decoded.programs_refused > refused:
                    self.program_starts.append(None)
                executed, refused = decoded.programs_executed, decoded.programs_refused
            elif (topic in (PARAMETERS_TOPIC, PARAMETER_EVENTS_TOPIC)
                  and decoded.node == node_name(PLANT_NODE)):
                values = {p.name: parameter_value(p.value)
                          for p in [*decoded.new_parameters, *decoded.changed_parameters]}
                if topic == PARAMETERS_TOPIC and self.snapshot is None:
                    self.snapshot = values
                elif self.snapshot is not None:
                    self.inputs.append(_Input(log_time, "parameters", values))
        if not joint:
            raise LogError(f"{self.path} holds no {JOINT_STATES_TOPIC} of joint {JOINT_NAME!r}")
        self.log, self.stamp, self.theta, self.theta_dot, self.torque = (
            np.array(column) for column in zip(*joint))
        if np.any(np.diff(self.stamp) <= 0):
            raise LogError(f"{self.path}: the {JOINT_STATES_TOPIC} stamps do not increase")

    def stamp_of(self, log_time):
        """Reception time mapped onto the plant's clock, and the stamps of the samples around it."""
        after = int(np.searchsorted(self.log, log_time))
        before = max(after - 1, 0)
        after = min(after, len(self.log) - 1)
        span = self.log[after] - self.log[before]
        ratio = (self.stamp[after] - self.stamp[before]) / span if span > 0 else 1.0
        return (self.stamp[before] + (log_time - self.log[before]) * ratio,
                self.stamp[before], self.stamp[after])


def _configure(values, params, options):
    """ModelParameters and PlantOptions with the node parameter ``values`` applied."""
    model = {name: value for name, value in values.items() if name in PARAMETER_SPECS}
    plant = {OPTION_PARAMETERS[name]: value for name, value in values.items() if name in OPTION_PARAMETERS}
    return params.replace(**model) if model else params, replace(options, **plant)


class _Rerun:
    """Re-executions of a recording with inputs placed on chosen steps."""

    def __init__(self, recording):
        self.recording = recording
        params, options = ModelParameters(), PlantOptions()
        if recording.snapshot is not None:
            params, options = _configure(recording.snapshot, params, options)
        self.params, self.options = params, options
        self.command_timeout = (recording.snapshot or {}).get("command_timeout",
                                                              COMMAND_TIMEOUT)
        self.step_ns = options.step * 1e9
        self.rejected = []  # inputs refused in the last run
        inputs = recording.inputs
        if not any(i.kind != "parameters" for i in inputs):
            raise LogError(f"{recording.path} holds no input of the plant (no {PROGRAM_TOPIC}, "
                           f"{COMMAND_TOPIC} or {TORQUE_TOPIC})")
        first = recording.stamp_of(inputs[0].log_time)[1]
        origin = max(int(np.searchsorted(recording.stamp, first)) - 2, 0)
        if abs(recording.theta_dot[origin]) > REST_VELOCITY:
            raise LogError(
                f"{recording.path}: the plant is not at rest before the first input "
                f"(theta_dot = {recording.theta_dot[origin]:.3g} rad/s at "
                f"{(recording.stamp[origin] - recording.stamp[0]) * 1e-9:.3f} s); offline replay "
                f"needs the run from a rest posture")
        self.origin = origin
        self.s0 = recording.stamp[origin]
        self.plant = PlantSimulator(params, options, float(recording.theta[origin]))
        self.sample_steps = np.rint((recording.stamp - self.s0) / self.step_ns).astype(np.int64)
        #: the plant's tick: the usual spacing of its joint samples [s]
        self.tick = (float(np.median(np.diff(recording.stamp))) * 1e-9
                     if len(recording.stamp) > 1 else options.step)

    def steps(self, stamp):
        return int(round((stamp - self.s0) / self.step_ns))

    def candidates(self, entry, later=0):
        """Steps on which ``entry`` may have been applied, the likeliest first: within the
        ticks around its reception (``later`` > 0: the steps of the ``later``-th tick after
        those instead, for a plant whose callback ran late; < 0: a tick before, for a parameter
        change, which rclpy publishes after the plant applied it)."""
        estimate, before, after = self.recording.stamp_of(entry.log_time)
        low = max(self.steps(before) - _SEARCH_MARGIN, 0)
        high = self.steps(after) + _SEARCH_MARGIN
        target = (estimate - self.s0) / self.step_ns
        if later:
            index = int(np.searchsorted(self.recording.stamp, after)) + later
            if not 0 < index < len(self.recording.stamp):
                return []
            low = self.steps(self.recording.stamp[index - 1]) + _SEARCH_MARGIN + 1
            high = self.steps(self.recording.stamp[index]) + _SEARCH_MARGIN
        return sorted(range(low, high + 1), key=lambda k: (abs(k - target), k))

    def run(self, steps, inputs, first, last):
        """PlantStates at the joint samples ``first``..``last`` (indices), inputs[i] applied
        at step ``steps[i]``."""
        plant, step = self.plant, self.options.step
        plant.params, plant.options = self.params, self.options
        plant.reset(float(self.recording.theta[self.origin]))
        timeout, states, self.rejected = self.command_timeout, [], []
        pending = iter(zip(steps, inputs))
        upcoming = next(pending, None)
        for index in range(first, last + 1):
            k = self.sample_steps[index]
            while upcoming is not None and upcoming[0] <= k:
                plant.advance_to(upcoming[0] * step)
                timeout = self._apply(upcoming[1], timeout)
                upcoming = next(pending, None)
            plant.advance_to(k * step)
            states.append(plant.state)
        return states

    def _apply(self, entry, timeout):
        """Apply one input; one the plant refuses (as the node did: malformed, non-finite, a
        program from another posture) changes nothing and is listed in ``rejected``."""
        plant = self.plant
        try:
            if entry.kind == "program":
                plant.load_program(entry.value, start_time=None if entry.start is None
                                   else max(entry.start, plant.t))
            elif entry.kind == "command":
                plant.set_command(*entry.value, timeout=timeout)
            elif entry.kind == "torque":
                plant.set_external_torque(entry.value)
            else:
                plant.params, plant.options = _configure(entry.value, plant.params,
                                                         plant.options)
                timeout = entry.value.get("command_timeout", timeout)
        except InvalidInputError:
            self.rejected.append(entry)
        return timeout

    def mismatch(self, states, first):
        """Largest |recorded - re-executed| of theta, theta_dot and torque (in rad, rad/s and
        N*m: all at rounding level when the inputs are on the plant's steps) at the samples
        from ``first``. The torque tells the step of an input at the next sample already."""
        if not states:
            return math.inf
        window = slice(first, first + len(states))
        recording = self.recording
        return max(float(np.max(np.abs(recorded[window] - [getattr(s, name) for s in states])))
                   for name, recorded in (("theta", recording.theta),
                                          ("theta_dot", recording.theta_dot),
                                          ("torque", recording.torque)))


def replay_offline(path):
    """Re-execute the run recorded in bag ``path`` in the plant simulator; an OfflineReport."""
    recording = _Recording(BagReader(path))
    rerun = _Rerun(recording)
    inputs, steps, windows, unmatched = recording.inputs, [], [], None
    last_sample = len(recording.stamp) - 1
    programs = [entry for entry in inputs if entry.kind == "program"]
    reported = dict(zip(map(id, programs), recording.program_starts)) if len(
        recording.program_starts) == len(programs) else {}
    for position, entry in enumerate(inputs):
        span = entry.value[0, -1] if entry.kind == "program" else 0.0
        if id(entry) in reported:  # the plant said when it started it: no search
            start = reported[id(entry)]
            if start is not None:  # stamped programs start between steps: exactly there
                entry.start = (start - rerun.s0) * 1e-9
            k = (int(math.floor((start - rerun.s0) / rerun.step_ns + 1e-6)) if start is not None
                 else rerun.candidates(entry)[0])
            k = max(k, steps[-1]) if steps else k
            steps.append(k)
            first = int(np.searchsorted(rerun.sample_steps, k, side="right"))
            end = k + int((span + _TAIL) / rerun.options.step)
            last = min(int(np.searchsorted(rerun.sample_steps, end, side="right")) - 1, last_sample)
            windows.append((position, first, last))
            if unmatched is None and rerun.mismatch(
                    rerun.run(steps, inputs[:position + 1], first, last), first) >= EXACT:
                unmatched = position  # reproduced at its reported start, or the run differs
            continue
        following = (rerun.candidates(inputs[position + 1])[0] if position + 1 < len(inputs)
                     else None)
        candidates = ([k for k in rerun.candidates(entry) if not steps or k >= steps[-1]]
                      or steps[-1:])
        if unmatched is not None:  # the run differs from here on: no step can match any more
            candidates = candidates[:1]
        else:  # then the ticks after those, in case the plant took the input late (a busy CPU);
            # a parameter change is published after the plant applied it: earlier ticks too
            late_ticks = max(1, math.ceil(LATE_SEARCH / rerun.tick))
            shifts = list(range(1, late_ticks + 1))
            if entry.kind == "parameters":
                shifts += [-shift for shift in range(1, late_ticks + 1)]
            candidates = itertools.chain(candidates, *(
                (k for k in rerun.candidates(entry, later) if not steps or k >= steps[-1])
                for later in shifts))
        best = None
        for k in candidates:
            end = k + int((span + _TAIL) / rerun.options.step)
            if following is not None:
                end = max(min(end, following), k + 1)
            first = int(np.searchsorted(rerun.sample_steps, k, side="right"))
            last = min(int(np.searchsorted(rerun.sample_steps, end, side="right")) - 1, last_sample)
            error = rerun.mismatch(rerun.run(steps + [k], inputs[:position + 1], first, last),
                                   first)
            if best is None or error < best[0]:
                best = (error, k, first, last)
            if error < EXACT:
                break
        steps.append(best[1])
        windows.append((position, best[2], best[3]))
        if unmatched is None and best[0] >= EXACT:
            unmatched = position
    states = rerun.run(steps, inputs, rerun.origin, last_sample)
    return _report(recording, rerun, steps, windows, states, unmatched)


def _report(recording, rerun, steps, windows, states, unmatched):
    origin = rerun.origin
    simulated = {name: np.array([getattr(s, name) for s in states])
                 for name in ("theta", "theta_dot", "torque")}
    recorded = {"theta": recording.theta[origin:], "theta_dot": recording.theta_dot[origin:],
                "torque": recording.torque[origin:]}
    errors = {name: float(np.max(np.abs(recorded[name] - simulated[name]))) for name in recorded}
    sample_logs = recording.log[origin:]
    for log_time, rows in recording.states:
        # A tick publishes its joint state, then its state: pair with the last joint state.
        index = int(np.searchsorted(sample_logs, log_time, side="right")) - 1
        if index < 0:
            continue
        for name, value in rows.items():
            if hasattr(states[index], name):
                key = f"state.{name}"
                errors[key] = max(errors.get(key, 0.0), abs(value - getattr(states[index], name)))
    programs, rejected = [], {}
    refused = {id(entry) for entry in rerun.rejected}
    for entry in rerun.rejected:
        rejected[entry.kind] = rejected.get(entry.kind, 0) + 1
    start_ns = recording.log[0]
    for position, first, last in windows:
        entry = recording.inputs[position]
        if entry.kind != "program" or id(entry) in refused:
            continue
        estimate = recording.stamp_of(entry.log_time)[0]
        window = slice(first - origin, last - origin + 1)
        programs.append(ProgramReplay(
            (entry.log_time - start_ns) * 1e-9,
            (rerun.s0 + steps[position] * rerun.step_ns - estimate) * 1e-9,
            last - first + 1,
            float(np.max(np.abs(recorded["theta"][window] - simulated["theta"][window])))))
    source = (f"{PARAMETERS_TOPIC} snapshot of {node_name(PLANT_NODE)}" if recording.snapshot is not None
              else "defaults (no parameter snapshot of /spinal_plant in the bag)")
    kinds = {}
    for entry in recording.inputs:
        kinds[entry.kind] = kinds.get(entry.kind, 0) + 1
    first_unmatched = None if unmatched is None else (
        recording.inputs[unmatched].kind,
        (recording.inputs[unmatched].log_time - start_ns) * 1e-9)
    return OfflineReport(programs, kinds, len(states), source, errors, first_unmatched,
                         rejected)
