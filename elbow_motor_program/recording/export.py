"""Export of recorded runs to CSV files and figures (no ROS); the CLI is in apps.cli.

``export BAG --csv DIR`` writes one CSV per topic (times in s from the bag's first message,
SI units in the column names) and, for topics of 2-D arrays (programs), plan responses,
joint trajectories and impedance schedules, one CSV per message (stimulation commands: one row
per pulse, columns per channel); ``export BAG --plot FILE`` draws the run (joint angle and
equilibrium angle, velocity, excitation and co-activation, torques) with the program arrivals
marked and numbered, optionally only a window of it (``--from``/``--to``, s from the first
message); the figure's folder is created if missing. If the bag holds them, the controller-facing
outputs are drawn too: the planned joint trajectory over the joint angle and the planned
feedforward torque over the torques (each point at header.stamp + time_from_start), an axis of
the impedance schedules (stiffness, damping) and one of the stimulation pulses (pulse width per
channel, and current where it varies; with the device bridge's ``fes_device/sent``, what was
written to the stimulator beside what was commanded: pulse width and current per channel, each
pulse when it was written), every header stamp placed on the log-time axis through the joint
states' stamps (:func:`run_figure`). Long exports report progress through a callback.
"""

import csv
import math
from pathlib import Path

import numpy as np

from elbow_motor_program.core.arrays import multiarray_to_matrix, stamp_seconds
from elbow_motor_program.core.errors import InvalidInputError, LogError
from elbow_motor_program.core.names import (COMMAND_TOPIC, DEVICE_SENT_TOPIC, IMPEDANCE_TOPIC,
                                            JOINT_NAME,
                                            JOINT_STATES_TOPIC, JOINT_TRAJECTORY_TOPIC,
                                            PROGRAM_TOPIC, STATE_TOPIC, STIMULATION_TOPIC,
                                            TORQUE_TOPIC, UNITS)
from elbow_motor_program.recording.bag import BagReader
from elbow_motor_program.recording.decoding import parameter_value

#: Row names of the 3 x K programs.
PROGRAM_ROWS = ("t", "beta", "N")
#: Units of the PlanMovement fields (the plant's signals are in core.names.UNITS).
FIELD_UNITS = {"p0": "rad", "pf": "rad", "p_h": "-", "duration": "s", "ri_gain": "1/rad",
               "cost": "N*m*rad/s", "solve_time": "s", "final_error": "rad",
               "max_deviation": "rad"}
#: The 1-D Float64MultiArray topics without a layout label, and their values.
NAMED_VALUES = {COMMAND_TOPIC: ("beta", "N")}
#: Messages between two progress reports.
PROGRESS_EVERY = 50_000


class _Progress:
    """Counts messages and calls ``report(line)`` every ``every`` of them (no-op without it)."""

    def __init__(self, report, every, reader):
        self.report, self.every, self.count = report, max(int(every), 1), 0
        self.start, self.length = reader.start_time, (reader.end_time - reader.start_time) * 1e-9

    def __call__(self, message, what=""):
        self.count += 1
        if self.report is not None and self.count % self.every == 0:
            seconds = (message.log_time - self.start) * 1e-9
            self.report(f"{self.count} messages{what}, at {seconds:.0f} s of {self.length:.0f} s")


def _column(name):
    key = name.rsplit(".", 1)[-1]
    unit = UNITS.get(key) or FIELD_UNITS.get(key)
    return f"{name} [{unit}]" if unit else name


def _slug(topic):
    return topic.strip("/").replace("/", "__") or "root"


def _flat(value, prefix=""):
    """{column: value} of a decoded message: nested fields dotted, arrays indexed."""
    if hasattr(value, "__dataclass_fields__"):
        result = {}
        for name in value.__dataclass_fields__:
            if name != "__msgtype__":
                result.update(_flat(getattr(value, name), f"{prefix}{name}."))
        return result
    key = prefix[:-1]
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) and hasattr(value[0], "__dataclass_fields__"):
            result = {}
            for index, item in enumerate(value):
                result.update(_flat(item, f"{key}[{index}]."))
            return result
        return {f"{key}[{index}]": item for index, item in enumerate(np.asarray(value).tolist())}
    return {key: value}


def _stamp(header):
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _rows(reader, topic, folder, start, progress):
    """CSV rows of one topic (dicts), writing per-message files into ``folder`` on the way."""
    type_name, rows = reader.topics[topic].type, []
    for number, message in enumerate(reader.messages([topic])):
        progress(message, f" ({topic})")
        decoded = reader.decode(message)
        row = {"time [s]": round((message.log_time - start) * 1e-9, 9)}
        if type_name == "sensor_msgs/msg/JointState":
            row["stamp [s]"] = _stamp(decoded.header)
            for i, joint in enumerate(decoded.name):
                for field in ("position", "velocity", "effort"):
                    values = getattr(decoded, field)
                    if i < len(values):
                        row[f"{joint}.{field} [{UNITS[field]}]"] = float(values[i])
        elif type_name.endswith("msg/MotorProgram"):
            path = folder / f"{_slug(topic)}_{number:03d}.csv"
            columns = {"t": decoded.t, "beta": decoded.beta, "N": decoded.n,
                       "theta": decoded.theta, "theta_dot": decoded.theta_dot}
            columns = {name: values for name, values in columns.items()
                       if len(values) == len(decoded.t)}
            _write_csv(path, [dict(zip(map(_column, columns), values))
                              for values in zip(*columns.values())])
            row.update({"stamp [s]": stamp_seconds(decoded.header.stamp),
                        "joint": decoded.joint_name, _column("cost"): decoded.cost,
                        "model_hash": decoded.model_hash, "samples": len(decoded.t),
                        "file": path.name})
        elif type_name == "trajectory_msgs/msg/JointTrajectory":
            path = folder / f"{_slug(topic)}_{number:03d}.csv"
            _write_csv(path, [_trajectory_row(decoded.joint_names, point)
                              for point in decoded.points])
            row.update({"stamp [s]": stamp_seconds(decoded.header.stamp),
                        "joints": " ".join(decoded.joint_names),
                        "points": len(decoded.points), "file": path.name})
        elif type_name.endswith("msg/ImpedanceTrajectory"):
            path = folder / f"{_slug(topic)}_{number:03d}.csv"
            columns = {"time_from_start": [_seconds(d) for d in decoded.time_from_start],
                       **{name: getattr(decoded, name) for name in IMPEDANCE_COLUMNS}}
            _write_csv(path, [dict(zip(map(_column, columns), values))
                              for values in zip(*columns.values())])
            row.update({"stamp [s]": stamp_seconds(decoded.header.stamp),
                        "joint": decoded.joint_name, "inertia [kg*m^2]": decoded.inertia,
                        "model_hash": decoded.model_hash,
                        "samples": len(decoded.time_from_start), "file": path.name})
        elif type_name.endswith("msg/StimulationCommand"):
            row.update({"stamp [s]": stamp_seconds(decoded.header.stamp),
                        _column("frequency"): decoded.frequency, "state": int(decoded.state),
                        "message": decoded.message})
            for i, channel in enumerate(decoded.channels):
                for name in ("pulse_width", "current", "drive"):
                    values = getattr(decoded, name)
                    if i < len(values):
                        row[_column(f"{channel}.{name}")] = float(values[i])
        elif type_name == "std_msgs/msg/Float64MultiArray" and len(decoded.layout.dim) == 2:
            matrix = multiarray_to_matrix(decoded)
            names = PROGRAM_ROWS if matrix.shape[0] == len(PROGRAM_ROWS) else [
                f"row{i}" for i in range(matrix.shape[0])]
            path = folder / f"{_slug(topic)}_{number:03d}.csv"
            _write_csv(path, [dict(zip(map(_column, names), column)) for column in matrix.T])
            row.update({"samples": matrix.shape[1], "file": path.name})
        elif type_name == "std_msgs/msg/Float64MultiArray":
            label = decoded.layout.dim[0].label.split(",") if decoded.layout.dim else []
            names = label if len(label) == len(decoded.data) else NAMED_VALUES.get(topic, ())
            if len(names) != len(decoded.data):
                names = [f"data[{i}]" for i in range(len(decoded.data))]
            row.update(zip(map(_column, names), map(float, decoded.data)))
        elif type_name == "rcl_interfaces/msg/ParameterEvent":
            for kind in ("new_parameters", "changed_parameters", "deleted_parameters"):
                for parameter in getattr(decoded, kind):
                    rows.append({**row, "node": decoded.node, "change": kind.split("_")[0],
                                 "name": parameter.name,
                                 "value": parameter_value(parameter.value)})
            continue
        elif type_name.endswith("srv/PlanMovement_Response"):
            flat = _flat(decoded)
            row.update({_column(key): value for key, value in flat.items()
                        if not key.startswith(("commands.", "prediction.", "prediction_names"))})
            if decoded.prediction.data.size:
                prediction = multiarray_to_matrix(decoded.prediction)
                commands = multiarray_to_matrix(decoded.commands)
                path = folder / f"{_slug(topic)}_{number:03d}.csv"
                names = ["t", *decoded.prediction_names][:prediction.shape[0] + 1]
                _write_csv(path, [dict(zip(map(_column, names), values))
                                  for values in np.vstack([commands[0], prediction]).T])
                row["file"] = path.name
        else:
            row.update({_column(key): value for key, value in _flat(decoded).items()})
        rows.append(row)
    return rows


#: Arrays of an ImpedanceTrajectory, one CSV column each.
IMPEDANCE_COLUMNS = ("equilibrium", "stiffness", "damping", "feedforward_torque")


def _seconds(duration):
    return duration.sec + 1e-9 * duration.nanosec


def _trajectory_row(joints, point):
    """One CSV row of a JointTrajectoryPoint: time and, per joint, the four arrays."""
    row = {_column("time_from_start"): _seconds(point.time_from_start)}
    for i, joint in enumerate(joints):
        for name in ("positions", "velocities", "accelerations", "effort"):
            values = getattr(point, name)
            if i < len(values):
                row[_column(f"{joint}.{name}")] = float(values[i])
    return row


def _write_csv(path, rows):
    columns = list(dict.fromkeys(key for row in rows for key in row))
    try:
        with open(path, "w", newline="") as stream:
            writer = csv.DictWriter(stream, columns)
            writer.writeheader()
            writer.writerows(rows)
    except OSError as error:
        raise LogError(f"cannot write {path}: {error.strerror}") from None


def export_csv(bag, folder, progress=None, every=PROGRESS_EVERY):
    """Write the CSV files of a bag into ``folder``; returns their paths. ``progress(line)`` is
    called every ``every`` messages."""
    reader, folder = BagReader(bag), Path(folder)
    counter = _Progress(progress, every, reader)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise LogError(f"cannot create {folder}: {error.strerror}") from None
    written = []
    for topic in sorted(reader.topics):
        rows = _rows(reader, topic, folder, reader.start_time, counter)
        if rows:
            path = folder / f"{_slug(topic)}.csv"
            _write_csv(path, rows)
            written.append(path)
    return written


def export_plot(bag, path, start=None, end=None, progress=None, every=PROGRESS_EVERY):
    """Draw the recorded run into ``path`` (PNG, PDF, ... by its suffix; the folder is created
    if missing), only from ``start`` to ``end`` [s from the first message] if given;
    returns the path. ``progress(line)`` is called every ``every`` messages read."""
    from elbow_motor_program.plotting import figure_format, save
    figure_format(path)  # before reading a long bag
    save(run_figure(bag, start, end, progress, every), path)
    return Path(path)


#: What the plot reads.
PLOT_TOPICS = (JOINT_STATES_TOPIC, STATE_TOPIC, TORQUE_TOPIC, PROGRAM_TOPIC, JOINT_TRAJECTORY_TOPIC,
               IMPEDANCE_TOPIC, STIMULATION_TOPIC, DEVICE_SENT_TOPIC)
#: Schedules published ahead of their samples: read from before the window on.
_SCHEDULES = (JOINT_TRAJECTORY_TOPIC, IMPEDANCE_TOPIC)


def _nanoseconds(time):
    return time.sec * 1_000_000_000 + time.nanosec


def run_figure(bag, start=None, end=None, progress=None, every=PROGRESS_EVERY):
    """The Figure of :func:`export_plot`: joint angle (and the planned trajectory), velocity,
    excitation and co-activation, torques (and the planned feedforward torque), then, if the bag
    holds them, the impedance schedules and the stimulation pulses. Header stamps are placed on
    the time axis (log time from the first message) through the joint states' (stamp, log time)
    pairs, the inverse of how replay maps receptions onto stamps; a schedule stamped zero (start
    on arrival) starts at its reception."""
    from elbow_motor_program.plotting import degrees_axis, subplots
    reader = BagReader(bag)
    first, length = reader.start_time, (reader.end_time - reader.start_time) * 1e-9
    low = 0.0 if start is None else float(start)
    high = math.inf if end is None else float(end)
    if not 0.0 <= low < high:
        raise InvalidInputError(f"the plot window {low:g} s to {high:g} s is empty or starts "
                                f"before the first message (0 s)")
    if low > length:
        raise InvalidInputError(f"the plot window starts at {low:g} s, after the end of "
                                f"{reader.path.name} ({length:.1f} s after its first message)")
    counter = _Progress(progress, every, reader)
    series, clock, arrivals = {}, [], 0
    for message in reader.messages(PLOT_TOPICS):
        counter(message)
        seconds = (message.log_time - first) * 1e-9
        if message.topic == PROGRAM_TOPIC:
            arrivals += 1  # numbered from the bag's start, as replay --offline counts them
        if seconds > high:
            break
        if seconds < low and message.topic not in _SCHEDULES:
            continue
        if message.topic == PROGRAM_TOPIC:
            series.setdefault("programs", []).append((seconds, arrivals))
            continue
        decoded = reader.decode(message)
        if message.topic == JOINT_STATES_TOPIC and JOINT_NAME in decoded.name:
            i = list(decoded.name).index(JOINT_NAME)
            series.setdefault("joint", []).append((seconds, *(
                values[i] if i < len(values) else math.nan
                for values in (decoded.position, decoded.velocity, decoded.effort))))
            clock.append((_nanoseconds(decoded.header.stamp), seconds))
        elif message.topic == STATE_TOPIC and decoded.layout.dim:
            names = decoded.layout.dim[0].label.split(",")
            series.setdefault("state", []).append((seconds, dict(zip(names, decoded.data))))
        elif message.topic == TORQUE_TOPIC:
            series.setdefault("torque", []).append((seconds, decoded.data))
        elif message.topic == JOINT_TRAJECTORY_TOPIC and JOINT_NAME in decoded.joint_names:
            i = list(decoded.joint_names).index(JOINT_NAME)
            series.setdefault("trajectory", []).append((
                decoded.header.stamp, seconds, [_seconds(p.time_from_start) for p in decoded.points],
                [p.positions[i] if i < len(p.positions) else math.nan for p in decoded.points]))
        elif message.topic == IMPEDANCE_TOPIC and decoded.joint_name == JOINT_NAME:
            series.setdefault("impedance", []).append((
                decoded.header.stamp, seconds, list(map(_seconds, decoded.time_from_start)),
                decoded.stiffness, decoded.damping, decoded.feedforward_torque))
        elif message.topic in (STIMULATION_TOPIC, DEVICE_SENT_TOPIC):
            key = "stimulation" if message.topic == STIMULATION_TOPIC else "sent"
            for channel, width, current in zip(decoded.channels, decoded.pulse_width,
                                               decoded.current):
                series.setdefault(key, {}).setdefault(channel, []).append((
                    _nanoseconds(decoded.header.stamp), seconds, width, current))
    window = "" if (start, end) == (None, None) else f" between {low:g} s and {high:g} s"
    if "joint" not in series:
        raise LogError(f"{reader.path} holds no {JOINT_STATES_TOPIC} of joint {JOINT_NAME!r} "
                       f"to plot{window}")
    zero = clock[0][0]  # stamps count from the first joint state's, in float64 to the ns
    clock_stamp = np.array([stamp - zero for stamp, _ in clock]) * 1e-9
    clock_seconds = np.array([seconds for _, seconds in clock])

    def on_axis(stamps):
        """Stamps [s after the first joint state's] on the time axis [s]."""
        return stamps + np.interp(stamps, clock_stamp, clock_seconds - clock_stamp)

    def inside(t, *columns):
        keep = (t >= low) & (t <= high)
        return [np.asarray(values, dtype=float)[keep] for values in (t, *columns)]

    def schedules(key):
        """(t, *columns) of the schedules of ``key`` in the window, NaN between two of them."""
        parts = []
        for stamp, arrival, offsets, *columns in series.get(key, []):
            origin = ((_nanoseconds(stamp) - zero) * 1e-9 if _nanoseconds(stamp) else
                      arrival + np.interp(arrival, clock_seconds, clock_stamp - clock_seconds))
            parts.append(np.vstack(inside(on_axis(origin + np.asarray(offsets)), *columns)))
            parts.append(np.full((len(columns) + 1, 1), math.nan))
        return np.hstack(parts)[:, :-1] if parts else None

    if "sent" in series:
        series.setdefault("stimulation", {})
    extra = [key for key in ("impedance", "stimulation") if key in series]
    figure, axes = subplots(4 + len(extra), 1, figsize=(10, 10 + 2.5 * len(extra)), sharex=True)
    t, theta, theta_dot, effort = np.array(series["joint"]).T
    state_t = [seconds for seconds, _ in series.get("state", [])]

    def state(name):
        return [values.get(name, math.nan) for _, values in series.get("state", [])]

    axes[0].plot(t, theta, label="joint position θ")
    axes[0].plot(state_t, state("beta"), ":", label="equilibrium β")
    if "trajectory" in series:
        axes[0].plot(*schedules("trajectory"), "--", label="planned θ (joint_trajectory)")
    axes[0].set_ylabel("angle (rad)")
    degrees_axis(axes[0])
    axes[1].plot(t, theta_dot)
    axes[1].set_ylabel("velocity (rad/s)")
    degrees_axis(axes[1], "deg/s")
    axes[2].step(state_t, state("N"), where="post", label="excitation N")
    axes[2].plot(state_t, state("c"), "--", label="co-activation c")
    axes[2].set_ylabel("(-)")
    axes[3].plot(t, effort, label="muscle torque T")
    if "torque" in series:
        torque_t, torque = np.array(series["torque"]).T
        axes[3].step(torque_t, torque, where="post", label="external torque")
    axes[3].set_ylabel("torque (N·m)")
    if "impedance" in series:
        impedance_t, stiffness, damping, feedforward = schedules("impedance")
        axes[3].plot(impedance_t, feedforward, "--", label="planned feedforward torque")
        axis = axes[4]
        axis.plot(impedance_t, stiffness, label="stiffness σ")
        axis.set_ylabel("stiffness (N·m/rad)")
        twin = axis.twinx()
        twin.plot(impedance_t, damping, "--", color="tab:orange", label="damping B")
        twin.set_ylabel("damping (N·m·s/rad)")
        axis.legend(*(a + b for a, b in zip(axis.get_legend_handles_labels(),
                                            twin.get_legend_handles_labels())), fontsize=8)
    if "stimulation" in series:
        axis, currents, sent, colors = axes[-1], [], [], {}

        def pulses_on_axis(pulses):
            stamps, arrivals, widths, amplitudes = (np.array(column) for column in zip(*pulses))
            # a pulse stamped zero (no instant given) is placed at its reception
            placed = np.where(stamps != 0, on_axis((stamps - zero) * 1e-9), arrivals)
            return inside(placed, widths, amplitudes)

        for channel, pulses in series["stimulation"].items():
            pulse_t, widths, amplitudes = pulses_on_axis(pulses)
            line, = axis.step(pulse_t, widths * 1e6, where="post", label=f"{channel} pulse width")
            colors[channel] = line.get_color()
            currents.append((channel, pulse_t, amplitudes))
        # what fes_device wrote to the stimulator, each pulse when it was written, beside what
        # was commanded
        for channel, pulses in series.get("sent", {}).items():
            pulse_t, widths, amplitudes = pulses_on_axis(pulses)
            line, = axis.plot(pulse_t, widths * 1e6, "x", markersize=4, color=colors.get(channel),
                              label=f"{channel} pulse width sent to the device")
            colors.setdefault(channel, line.get_color())
            sent.append((channel, pulse_t, amplitudes))
        axis.set_ylabel("pulse width (µs)")
        if sent or any(np.ptp(amplitudes) > 0 for _, _, amplitudes in currents if len(amplitudes)):
            twin = axis.twinx()
            for channel, pulse_t, amplitudes in currents:
                twin.step(pulse_t, amplitudes * 1e3, ":", where="post", color=colors[channel],
                          label=f"{channel} current")
            for channel, pulse_t, amplitudes in sent:
                twin.plot(pulse_t, amplitudes * 1e3, "+", markersize=4, color=colors[channel],
                          label=f"{channel} current sent to the device")
            twin.set_ylabel("current (mA)")
            twin.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel(f"time from the first message (s), {reader.path.name}")
    programs = series.get("programs", [])
    for index, axis in enumerate(axes):
        for number, (arrival, _) in enumerate(programs):
            axis.axvline(arrival, color="tab:red", alpha=0.5, linewidth=1,
                         label="program arrival" if number == 0 and index == 0 else None)
        axis.grid(alpha=0.3)
        if axis.get_legend_handles_labels()[0] and axis.get_legend() is None:
            axis.legend(fontsize=8, loc="best")
    for arrival, number in programs:
        axes[0].annotate(f"program {number}", (arrival, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(2, -2), textcoords="offset points", va="top", fontsize=8,
                         color="tab:red", rotation=90)
    if start is not None or end is not None:
        axes[-1].set_xlim(low, min(high, length))
    figure.suptitle(f"{reader.path.name}: {len(t)} joint states{window or f' over {length:.1f} s'}"
                    f", {len(programs)} program{'s' if len(programs) != 1 else ''}")
    return figure
