"""Per-muscle electrical stimulation (FES) of a program, ROS-free: calibration, recruitment
curves, the pulse schedule and the safety logic of a stimulator.

Drives. The program's muscle inputs u_f(t), u_e(t) (eq. (6), the inputs of eq. (5)) are what
stimulation must realise. Pulse k is sent at t_k = k / frequency from the program's start and
its drive holds for its period [t_k, t_k+1). Two designs (``design``, :data:`DRIVE_DESIGNS`):

* ``"matched"`` (default): the period means below, corrected by least squares so that the
  model's stimulated muscles (eqs. (3)-(5), (8) with the drives held per period, as the plant
  with ``muscles = stimulated`` integrates them) follow the planned theta(t) and theta_dot(t)
  through the movement and :data:`DESIGN_LOOKAHEAD` of the final posture; each drive stays
  within [0, 1] and near its period mean (:data:`DESIGN_WEIGHT`). Without the spinal reflex
  nothing pulls a stimulated joint back, so the few-tenths-of-a-degree errors of held period
  means persist; measured against direct execution at 40 Hz (Fig. 2, 100->60 deg in 0.4 s,
  40->100 deg in 0.6 s): 0.15, 0.02, 0.07 deg instead of 0.41, 0.41, 0.58 deg, with drives
  within 0.04 of the means. It costs about 10 ms for Fig. 2 and 0.3 s for a 4 s program
  (period means: 0.4 and 80 ms; benchmarks/bench_stimulation.py).
* ``"period_mean"``: the mean drive over the period (a sample at the pulse instant would lag the
  plan by half a period; an activation-matched, exponentially weighted mean tracked worse).

After the end the final posture's drives hold.

Recruitment. Each channel modulates one quantity q (pulse width [s] or current [A]; the other is
fixed). Its recruitment curve u = R(q) is 0 up to ``threshold``, rises to 1 at ``saturation``
(linear, or a logistic normalised to pass through both points) and stays 1 beyond. The inverse
curve (:meth:`ChannelCalibration.stimulation`) maps a drive to q; drives at or below
``deadband`` give no pulse (q = 0). ``max_pulse_width``, ``max_current`` are hard limits and
``max_step`` bounds the change of q from one pulse to the next.

Safety (:class:`Stimulator`): a program is converted whole and refused whole, with a sentence,
if any pulse would exceed a limit or a step bound (never clipped). Stop, a refused or stale
program (its t = 0 more than ``max_start_delay`` past at arrival), a dead upstream (nothing fed
to the watchdog for ``watchdog_timeout``) and a pulse more than ``max_lateness`` late ramp every
channel linearly to zero within ``ramp_down_time``; after a program's end its final posture's pulse
holds for ``hold_after_end``, then the same ramp. A late pulse is sent late, never skipped, so the
step bound holds for what is delivered.
"""

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
from scipy.optimize import lsq_linear

from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.outputs.trajectory import sample_states

MUSCLES = ("flexor", "extensor")
MODULATIONS = ("pulse_width", "current")
SHAPES = ("linear", "sigmoid")
#: Midpoints per pulse period for the period-mean drive.
MEAN_POINTS = 5
#: The drive designs of :func:`stimulation_schedule` (see the module docstring).
DRIVE_DESIGNS = ("matched", "period_mean")
#: The matched design: RK4 sub-steps per pulse period; the cost of a drive's departure from its
#: period mean against the movement error [rad per unit drive; 0.1: a drive 0.01 off its mean
#: weighs as much as a 0.001 rad error at one sub-step, chosen so that drives stay within about
#: 0.04 of the means]; the weight of the velocity error [s]; pulses designed together (cost and
#: memory grow with their square); the look-ahead past them and past the end [s].
DESIGN_SUBSTEPS = 5
DESIGN_WEIGHT = 0.1
DESIGN_VELOCITY_WEIGHT = 0.02
DESIGN_BLOCK = 40
DESIGN_LOOKAHEAD = 0.3
_DESIGN_EPSILON = 1e-6  # finite-difference step of a drive

#: (unit, low, high) of every :class:`StimulationOptions` field (the node's descriptors).
OPTION_RANGES = {
    "frequency": ("Hz", 1.0, 200.0),
    "ramp_down_time": ("s", 0.005, 10.0),
    "hold_after_end": ("s", 0.0, 60.0),
    "watchdog_timeout": ("s", 0.01, 10.0),
    "max_start_delay": ("s", 0.0, 10.0),
    "max_lateness": ("s", 0.001, 1.0),
}


@dataclass(frozen=True)
class StimulationOptions:
    """Timing of the stimulator (ranges in :data:`OPTION_RANGES`).

    Attributes:
        frequency: pulse rate [Hz] (40 Hz: fused contractions of most muscles).
        ramp_down_time: every channel reaches zero within this time of a stop [s].
        hold_after_end: the last pulse of a program repeats for this long, then ramps [s].
        watchdog_timeout: ramp down when upstream has been silent this long [s].
        max_start_delay: a program whose t = 0 is longer ago than this at arrival is stale [s].
        max_lateness: ramp down when a pulse is this late (the node cannot keep time) [s].
    """

    frequency: float = 40.0
    ramp_down_time: float = 0.25
    hold_after_end: float = 0.5
    watchdog_timeout: float = 0.5
    max_start_delay: float = 0.1
    max_lateness: float = 0.1

    def __post_init__(self):
        for name, (unit, low, high) in OPTION_RANGES.items():
            object.__setattr__(self, name, check_range(name, getattr(self, name), low, high,
                                                       unit=unit))
        if self.ramp_pulses < 1:
            raise InvalidInputError(
                f"ramp_down_time = {self.ramp_down_time:g} s is shorter than one pulse period "
                f"({1 / self.frequency:g} s at frequency = {self.frequency:g} Hz)")

    @property
    def period(self):
        return 1.0 / self.frequency

    @property
    def ramp_pulses(self):
        """Pulses of a ramp to zero: the last one is at most ramp_down_time after the start."""
        return int(math.floor(self.ramp_down_time * self.frequency + 1e-9))


#: Numeric calibration fields and their units (all finite and >= 0).
CHANNEL_UNITS = {"threshold": "s or A", "saturation": "s or A", "pulse_width": "s",
                 "current": "A", "max_pulse_width": "s", "max_current": "A",
                 "max_step": "s or A per pulse", "steepness": "-", "deadband": "-"}


@dataclass(frozen=True)
class ChannelCalibration:
    """One stimulator channel. ``modulation`` names the quantity q the recruitment curve is
    over; the other one is fixed at ``pulse_width`` [s] or ``current`` [A]. ``threshold`` and
    ``saturation`` are in q's unit, as is ``max_step`` (largest |q_k - q_k-1|). ``steepness``
    shapes the sigmoid; drives <= ``deadband`` give no pulse (1e-4: a planned drive stays above
    it for most of a movement; 0.005 cost up to 2.5 deg in the round trip)."""

    name: str
    muscle: str
    threshold: float
    saturation: float
    max_pulse_width: float
    max_current: float
    max_step: float
    modulation: str = "pulse_width"
    shape: str = "linear"
    pulse_width: float = 0.0
    current: float = 0.0
    steepness: float = 8.0
    deadband: float = 1e-4

    def __post_init__(self):
        where = f"channel {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise InvalidInputError(f"channel name = {self.name!r}: a non-empty name is required")
        for key, allowed in (("muscle", MUSCLES), ("modulation", MODULATIONS), ("shape", SHAPES)):
            if getattr(self, key) not in allowed:
                raise InvalidInputError(f"{where}: {key} = {getattr(self, key)!r} is unknown; "
                                        f"one of {', '.join(allowed)} is required")
        for key, unit in CHANNEL_UNITS.items():
            value = getattr(self, key)
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise InvalidInputError(f"{where}: {key} = {value!r} is not a number") from None
            if not math.isfinite(number) or number < 0.0:
                raise InvalidInputError(f"{where}: {key} = {number:g} [{unit}] must be finite and "
                                        f">= 0")
            object.__setattr__(self, key, number)
        if self.threshold >= self.saturation:
            raise InvalidInputError(f"{where}: threshold = {self.threshold:g} must be below "
                                    f"saturation = {self.saturation:g}")
        fixed = "current" if self.modulation == "pulse_width" else "pulse_width"
        if not 0.0 < getattr(self, fixed) <= getattr(self, "max_" + fixed):
            raise InvalidInputError(
                f"{where}: the fixed {fixed} = {getattr(self, fixed):g} must lie in (0, "
                f"max_{fixed} = {getattr(self, 'max_' + fixed):g}]")
        if self.threshold >= self.limit:
            raise InvalidInputError(f"{where}: threshold = {self.threshold:g} must be below the "
                                    f"limit max_{self.modulation} = {self.limit:g}")
        if not 0.0 < self.deadband < 1.0:
            raise InvalidInputError(f"{where}: deadband = {self.deadband:g} must lie in (0, 1)")
        if self.shape == "sigmoid" and not 0.1 <= self.steepness <= 50.0:
            raise InvalidInputError(f"{where}: steepness = {self.steepness:g} must lie in "
                                    f"[0.1, 50] for a sigmoid")
        onset = self.stimulation(np.nextafter(self.deadband, 1.0))
        if self.max_step < onset:
            raise InvalidInputError(
                f"{where}: max_step = {self.max_step:g} is below the onset stimulation "
                f"{onset:g} (threshold plus the deadband's recruitment): the channel could never "
                f"switch on")

    @property
    def limit(self):
        """The hard limit of the modulated quantity."""
        return getattr(self, "max_" + self.modulation)

    @property
    def max_drive(self):
        """The largest drive reachable within the limit."""
        return float(self.recruitment(min(self.limit, self.saturation)))

    def _logistic(self, x):
        return 1.0 / (1.0 + np.exp(-self.steepness * (x - 0.5)))

    def recruitment(self, q):
        """Drive u in [0, 1] recruited by the modulated quantity q (arrays or floats)."""
        x = np.clip((np.asarray(q, dtype=float) - self.threshold)
                    / (self.saturation - self.threshold), 0.0, 1.0)
        if self.shape == "sigmoid":
            low, high = self._logistic(0.0), self._logistic(1.0)
            x = (self._logistic(x) - low) / (high - low)
        return x

    def stimulation(self, drive):
        """The inverse curve: q realising ``drive`` (0 at or below the deadband; drives above
        1 map beyond saturation, which callers check against the limit)."""
        u = np.asarray(drive, dtype=float)
        x = np.maximum(u, 0.0)
        if self.shape == "sigmoid":
            low, high = self._logistic(0.0), self._logistic(1.0)
            level = np.clip(low + np.minimum(x, 1.0) * (high - low), 1e-300, 1.0 - 1e-16)
            x = np.where(u > 1.0, u, 0.5 - np.log(1.0 / level - 1.0) / self.steepness)
        q = self.threshold + x * (self.saturation - self.threshold)
        return np.where(u > self.deadband, q, 0.0)

    def pulse(self, q):
        """(pulse_width [s], current [A]) of modulated value q; (0, 0) for no pulse."""
        if q <= 0.0:
            return 0.0, 0.0
        return (q, self.current) if self.modulation == "pulse_width" else (self.pulse_width, q)

    def modulated(self, pulse_width, current):
        """q of a delivered (pulse_width, current)."""
        return pulse_width if self.modulation == "pulse_width" else current


@dataclass(frozen=True)
class Calibration:
    """The stimulator's channels: at least one, unique names, each muscle at most once."""

    channels: tuple

    def __post_init__(self):
        channels = tuple(self.channels)
        if not channels:
            raise InvalidInputError("calibration has no channels; at least one is required")
        names = [c.name for c in channels]
        muscles = [c.muscle for c in channels]
        for values, what in ((names, "name"), (muscles, "muscle")):
            repeated = sorted({v for v in values if values.count(v) > 1})
            if repeated:
                raise InvalidInputError(f"calibration: {what} {repeated[0]!r} appears on more "
                                        f"than one channel")
        object.__setattr__(self, "channels", channels)

    @property
    def names(self):
        return [c.name for c in self.channels]

    def check_ramp(self, options):
        """Refuse options whose ramp to zero would need a step beyond a channel's max_step."""
        for channel in self.channels:
            step = channel.limit / options.ramp_pulses
            if step > channel.max_step:
                raise InvalidInputError(
                    f"channel {channel.name!r}: ramp_down_time = {options.ramp_down_time:g} s "
                    f"gives {options.ramp_pulses} pulses at {options.frequency:g} Hz, a step of "
                    f"{step:g} from its limit, beyond max_step = {channel.max_step:g}")

    def drives(self, channels, pulse_widths, currents):
        """[u_f, u_e] recruited by delivered pulses (the inverse of the node's inverse
        recruitment); muscles without a channel get 0. Unknown channel names are refused."""
        by_name = {c.name: c for c in self.channels}
        drives = {muscle: 0.0 for muscle in MUSCLES}
        if not len(channels) == len(pulse_widths) == len(currents):
            raise InvalidInputError(
                f"stimulation arrays differ in length (channels {len(channels)}, pulse_width "
                f"{len(pulse_widths)}, current {len(currents)})")
        for name, width, current in zip(channels, pulse_widths, currents):
            if name not in by_name:
                raise InvalidInputError(f"stimulation for channel {name!r}, which the "
                                        f"calibration does not have ({', '.join(by_name)})")
            if not (math.isfinite(width) and math.isfinite(current)):
                raise InvalidInputError(f"stimulation of channel {name!r} is not finite")
            channel = by_name[name]
            drives[channel.muscle] = float(channel.recruitment(channel.modulated(width, current)))
        return np.array([drives[m] for m in MUSCLES])


def calibration_from_dict(data):
    """A Calibration of ``{"channels": {name: {field: value}}}``; unknown fields are refused."""
    if not isinstance(data, dict) or not isinstance(data.get("channels"), dict):
        raise InvalidInputError("calibration must be a mapping with 'channels': {name: {...}}")
    unknown = set(data) - {"channels"}
    if unknown:
        raise InvalidInputError(f"calibration: unknown key {sorted(unknown)[0]!r}; only "
                                f"'channels' is allowed")
    allowed = {f.name for f in fields(ChannelCalibration)} - {"name"}
    channels = []
    for name, values in data["channels"].items():
        if not isinstance(values, dict):
            raise InvalidInputError(f"channel {name!r}: a mapping of fields is required")
        bad = set(values) - allowed
        if bad:
            raise InvalidInputError(f"channel {name!r}: unknown field {sorted(bad)[0]!r}; allowed: "
                                    f"{', '.join(sorted(allowed))}")
        try:
            channels.append(ChannelCalibration(name=str(name), **values))
        except TypeError as error:  # a required field missing
            missing = [f.name for f in fields(ChannelCalibration)
                       if f.name not in values and f.name != "name"
                       and f.default is f.default_factory]
            raise InvalidInputError(f"channel {name!r}: missing field(s) "
                                    f"{', '.join(missing) or error}") from None
    return Calibration(tuple(channels))


def calibration_to_dict(calibration):
    return {"channels": {c.name: {f.name: getattr(c, f.name) for f in fields(c) if f.name != "name"}
                         for c in calibration.channels}}


def load_calibration(path):
    """The Calibration of a YAML file (see config/fes_calibration.yaml)."""
    import yaml
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise InvalidInputError(f"calibration file {path}: {error.strerror}") from None
    except yaml.YAMLError as error:
        raise InvalidInputError(f"calibration file {path} is not valid YAML: {error}") from None
    try:
        return calibration_from_dict(data)
    except InvalidInputError as error:
        raise InvalidInputError(f"calibration file {path}: {error}") from None


def with_overrides(calibration, overrides):
    """A Calibration with {"channel.field": value} overrides (e.g. ROS parameters), validated."""
    data = calibration_to_dict(calibration)
    for key, value in overrides.items():
        name, _, key_field = key.partition(".")
        if name not in data["channels"]:
            raise InvalidInputError(f"calibration override {key!r}: no channel {name!r}")
        data["channels"][name][key_field] = value
    return calibration_from_dict(data)


# -- the pulse schedule of a program -----------------------------------------------------------
@dataclass(frozen=True)
class StimulationSchedule:
    """Pulses of a program: ``time`` [s from its start] (k / frequency), ``drives`` 2 x P
    (u_f, u_e per pulse, as ``design`` chose them), ``values`` C x P (q per channel, calibration
    order), ``hold`` (q per channel of the final posture, sent for hold_after_end), ``design``
    (one of :data:`DRIVE_DESIGNS`)."""

    time: np.ndarray
    drives: np.ndarray
    values: np.ndarray
    calibration: Calibration = field(repr=False)
    hold: np.ndarray = None  # q per channel of the final posture, held after the end
    design: str = "matched"  # how the drives were chosen (DRIVE_DESIGNS)

    def outputs(self, k):
        """(pulse_widths, currents, drives per channel) of pulse k."""
        return _outputs(self.calibration, self.values[:, k])


def _outputs(calibration, values):
    widths, currents, drives = [], [], []
    for channel, q in zip(calibration.channels, values):
        width, current = channel.pulse(float(q))
        widths.append(width)
        currents.append(current)
        drives.append(float(channel.recruitment(q)) if q > 0.0 else 0.0)
    return widths, currents, drives


def program_drives(commands, states, params, times):
    """[u_f, u_e] of eq. (6) on the planned movement at ``times`` (constraint (10) clamped as
    the plant does; beyond the program's end its final posture)."""
    end = float(np.asarray(commands)[0, -1])
    x = sample_states(commands, states, np.minimum(times, end), params)
    return np.vstack(model.muscle_inputs(x[0], x[2], x[5], params, clamp_offset=True))


def _simulate(x0, drives, params, period):
    """theta and theta_dot (each Q * DESIGN_SUBSTEPS x B) at the sub-step ends of the model
    with stimulated muscles from ``x0``, ``drives`` (2 x Q x B) held per period."""
    x = np.repeat(np.asarray(x0, dtype=float)[:, None], drives.shape[2], axis=1)
    h = period / DESIGN_SUBSTEPS
    theta, theta_dot = [], []
    for q in range(drives.shape[1]):
        for _ in range(DESIGN_SUBSTEPS):
            x = model.stimulated_rk4_step(x, drives[:, q], h, params)
            theta.append(x[0])
            theta_dot.append(x[1])
    return np.array(theta), np.array(theta_dot), x


def matched_drives(commands, states, params, mean, hold, period):
    """The ``"matched"`` drives (2 x P, see the module docstring) from the period means
    ``mean`` (2 x P) and the final posture's ``hold`` (2), designed DESIGN_BLOCK pulses at a
    time from the state the previous ones reach: one Gauss-Newton step from the means (the map
    from drives to the movement is nearly linear: a second step changed the round trip by at most
    0.03 deg), the Jacobian by finite differences, all columns simulated at once."""
    commands = np.asarray(commands, dtype=float)
    start, end = commands[0, 0], commands[0, -1]
    count, look = mean.shape[1], int(math.ceil(DESIGN_LOOKAHEAD / period - 1e-9))
    times = start + (np.arange((count + look) * DESIGN_SUBSTEPS) + 1) * period / DESIGN_SUBSTEPS
    inside = times <= end + 1e-12
    planned = sample_states(commands, states, times[inside], params)
    outside = np.count_nonzero(~inside)
    reference = (np.concatenate([planned[0], np.full(outside, states[0, -1])]),
                 np.concatenate([planned[1], np.zeros(outside)]))
    drives = np.concatenate([mean, np.repeat(np.asarray(hold, dtype=float)[:, None], look, axis=1)],
                            axis=1)
    x = np.asarray(states[:, 0], dtype=float)
    for first in range(0, count, DESIGN_BLOCK):
        last = min(first + DESIGN_BLOCK, count)
        unknowns = 2 * (last - first)
        window = slice(first * DESIGN_SUBSTEPS, (last + look) * DESIGN_SUBSTEPS)
        goal = [r[window] for r in reference]
        batch = np.repeat(drives[:, first:last + look, None], unknowns + 1, axis=2)
        for j in range(unknowns):
            batch[j // (last - first), j % (last - first), j + 1] += _DESIGN_EPSILON
        theta, theta_dot, _ = _simulate(x, batch, params, period)
        jacobian = np.vstack([(theta[:, 1:] - theta[:, :1]) / _DESIGN_EPSILON,
                              DESIGN_VELOCITY_WEIGHT * (theta_dot[:, 1:] - theta_dot[:, :1])
                              / _DESIGN_EPSILON,
                              DESIGN_WEIGHT * np.eye(unknowns)])
        mean_block = mean[:, first:last]
        residual = np.concatenate([theta[:, 0] - goal[0],
                                   DESIGN_VELOCITY_WEIGHT * (theta_dot[:, 0] - goal[1]),
                                   np.zeros(unknowns)])  # the block starts at its means
        flat = mean_block.ravel()
        step = np.linalg.lstsq(jacobian, -residual, rcond=None)[0]
        if not np.all((flat + step >= 0.0) & (flat + step <= 1.0)):  # a drive at 0 or 1
            step = lsq_linear(jacobian, -residual, bounds=(-flat, 1.0 - flat), method="bvls").x
        drives[:, first:last] = np.clip(mean_block + step.reshape(mean_block.shape), 0.0, 1.0)
        if last < count:  # the next block starts from the state these drives reach
            x = _simulate(x, drives[:, first:last, None], params, period)[2][:, 0]
    return drives[:, :count]


def stimulation_schedule(commands, states, params, calibration, frequency,
                         previous=None, design="matched"):
    """The pulses of a program (see the module docstring; ``design`` one of
    :data:`DRIVE_DESIGNS`); raises InvalidInputError naming the first pulse a channel cannot
    deliver within its limit or step bound (from ``previous``, the values last delivered,
    default zeros)."""
    if design not in DRIVE_DESIGNS:
        raise InvalidInputError(f"drive design = {design!r} is not one of "
                                f"{', '.join(map(repr, DRIVE_DESIGNS))}")
    commands = np.asarray(commands, dtype=float)
    duration = commands[0, -1] - commands[0, 0]
    period = 1.0 / frequency
    count = int(math.floor(duration * frequency - 1e-9)) + 1  # pulses with t_k < the end
    times = np.arange(count) * period
    offsets = (np.arange(MEAN_POINTS) + 0.5) / MEAN_POINTS * period
    fine = (times[:, None] + offsets[None, :]).ravel() + commands[0, 0]
    drives = program_drives(commands, states, params, fine).reshape(2, count, MEAN_POINTS)
    drives = drives.mean(axis=2)
    end = program_drives(commands, states, params, np.array([commands[0, -1]]))[:, 0]
    if design == "matched":
        drives = matched_drives(commands, states, params, drives, end, period)
    values = np.zeros((len(calibration.channels), count))
    hold = np.zeros(len(calibration.channels))
    last = np.zeros(len(calibration.channels)) if previous is None else np.asarray(previous)
    for i, channel in enumerate(calibration.channels):
        drive = drives[MUSCLES.index(channel.muscle)]
        too_high = np.flatnonzero(drive > channel.max_drive + 1e-12)
        if too_high.size:
            k = too_high[0]
            raise InvalidInputError(
                f"the program needs a {channel.muscle} drive of {drive[k]:.3f} at t = "
                f"{times[k]:.3f} s; channel {channel.name!r} reaches at most "
                f"{channel.max_drive:.3f} within max_{channel.modulation} = {channel.limit:g}")
        values[i] = channel.stimulation(drive)
        hold[i] = channel.stimulation(end[MUSCLES.index(channel.muscle)])
        sequence = np.concatenate([[last[i]], values[i], [hold[i]]])
        steps = np.abs(np.diff(sequence))
        k = int(np.argmax(steps))
        if steps[k] > channel.max_step * (1 + 1e-12):
            when = f"t = {times[k]:.3f} s" if k < count else "the final posture"
            raise InvalidInputError(
                f"channel {channel.name!r} would change by {steps[k]:.4g} from pulse {k - 1} to "
                f"{k} ({when}), beyond max_step = {channel.max_step:g}")
        if end[MUSCLES.index(channel.muscle)] > channel.max_drive + 1e-12:
            raise InvalidInputError(
                f"the final posture needs a {channel.muscle} drive of "
                f"{end[MUSCLES.index(channel.muscle)]:.3f}; channel {channel.name!r} reaches at "
                f"most {channel.max_drive:.3f}")
    return StimulationSchedule(times, drives, values, calibration, hold, design)


# -- the stimulator's state machine --------------------------------------------------------------
@dataclass(frozen=True)
class Pulse:
    """What to send: pulse ``index`` due at ``time`` [s, the caller's clock] (state: running,
    holding or ramping), per channel pulse_width [s], current [A], the modulated ``values``,
    and ``drives``; ``message``: why, when ramping."""

    time: float
    index: int
    state: str
    values: tuple
    pulse_width: tuple
    current: tuple
    drives: tuple
    message: str = ""


class Stimulator:
    """The stimulator's safety logic on any clock (seconds): load programs, send pulses in
    sequence, ramp to zero on stop, stale program, watchdog or lateness.

    The caller calls :meth:`pulse` at (or after) :meth:`next_time` and sends what it returns;
    :meth:`feed` whenever upstream shows life."""

    def __init__(self, calibration, options=StimulationOptions()):
        calibration.check_ramp(options)
        self.calibration, self.options = calibration, options
        self.state = "idle"
        self.message = ""
        self.last = np.zeros(len(calibration.channels))  # values last delivered
        self._fed = None
        self._schedule = None
        self._origin = 0.0  # time of pulse index 0 of the current phase
        self._index = 0
        self._ramp = None  # (start values, pulses done) while ramping
        self._hold_until = 0.0
        self._pending = None  # (schedule, start) of a program spliced in at its start
        self._last_sent = -math.inf  # when the last pulse was due
        self.refused = 0

    def feed(self, now):
        """Upstream is alive at ``now``."""
        self._fed = now

    def next_time(self):
        """When the next pulse is due (None while idle)."""
        if self.state == "idle":
            return None
        due = self._origin + self._index * self.options.period
        if self._pending is not None and due > self._last_before(self._pending[1]) + 1e-9:
            return self._pending[1]
        return due

    def _last_before(self, instant):
        """When the running phase sends its last pulse before a program spliced in at
        ``instant``: at least half a period before it (no doublet closer than that; the gap
        stays below 1.5 periods)."""
        period = self.options.period
        return self._origin + math.floor((instant - 0.5 * period - self._origin) / period
                                         + 1e-9) * period

    def _hold_end(self):
        """When the running phase's final-posture pulses end (running or holding)."""
        if self.state == "holding":
            return self._hold_until
        return (self._origin + self._schedule.values.shape[1] * self.options.period
                + self.options.hold_after_end)

    def values_before(self, instant):
        """The values last delivered before a program starting at ``instant`` takes over (a
        splice into the running or holding phase; otherwise the values last delivered)."""
        if self.state not in ("running", "holding") or instant <= self.next_time() + 1e-9:
            return self.last
        index = int(round((self._last_before(instant) - self._origin) / self.options.period))
        if index < self._index:
            return self.last
        if self.state == "running" and index < self._schedule.values.shape[1]:
            return self._schedule.values[:, index]
        return self._schedule.hold

    def load(self, schedule, start, now, earliest=None):
        """Run ``schedule`` from ``start`` (its t = 0), received at ``now``; a program whose
        start has passed (or lies before ``earliest``, e.g. the end of its conversion) starts
        late, never in its middle (and at least half a period after the last pulse sent).
        Refused (InvalidInputError, and a ramp if stimulating) when
        stale or if its first pulse steps too far from the last one. While a program runs or
        holds, one that starts later is spliced in: the running one goes on until that start (as
        the plant does with programs stamped ahead, such as closed-loop replans), its last pulse
        at least half a period before it; one that starts after the running one's hold ends is
        refused (it would stretch the hold, or meet a ramp in progress)."""
        begin = max(float(start), now if earliest is None else max(now, earliest),
                    self._last_sent + 0.5 * self.options.period)  # no doublet
        splice = self.state in ("running", "holding") and begin > self.next_time() + 1e-9
        try:
            delay = now - start
            if delay > self.options.max_start_delay:
                raise InvalidInputError(
                    f"program is stale: its t = 0 was {delay:.3f} s ago at arrival, beyond "
                    f"max_start_delay = {self.options.max_start_delay:g} s")
            if splice and begin > self._hold_end() + 1e-9:
                raise InvalidInputError(
                    f"program starts at t = {begin:.3f} s, after the running program's final "
                    f"posture ends at {self._hold_end():.3f} s (hold_after_end = "
                    f"{self.options.hold_after_end:g} s): send it after the ramp to zero")
            before = self.values_before(begin)
            for i, channel in enumerate(self.calibration.channels):
                step = abs(schedule.values[i, 0] - before[i])
                if step > channel.max_step * (1 + 1e-12):
                    raise InvalidInputError(
                        f"channel {channel.name!r} would change by {step:.4g} at the program's "
                        f"first pulse, beyond max_step = {channel.max_step:g}")
        except InvalidInputError as error:
            self.refused += 1
            self.stop(now, f"program refused: {error}")
            raise
        self._fed = now if self._fed is None else max(self._fed, now)  # a program is life too
        if splice:
            self._pending = (schedule, begin)
            return
        self._pending = None
        self._schedule, self._origin, self._index = schedule, begin, 0
        self.state, self.message, self._ramp = "running", "", None

    def stop(self, now, reason):
        """Ramp every channel to zero within ramp_down_time (nothing to do while idle)."""
        if self.state in ("idle", "ramping"):
            if self.state == "ramping":
                return
            self.message = reason
            return
        self._begin_ramp(now, reason)

    def _begin_ramp(self, now, reason):
        due = self.next_time()
        self._pending = None
        self._origin, self._index = (due if due is not None else now), 0
        self.state, self.message = "ramping", reason
        self._ramp = (self.last.copy(), 0)
        self._schedule = None

    def pulse(self, now):
        """The next pulse (None while idle); checks the watchdog and lateness first."""
        if self.state == "idle":
            return None
        if self.state != "ramping":
            if self._fed is not None and now - self._fed > self.options.watchdog_timeout:
                self._begin_ramp(now, f"watchdog: upstream silent for {now - self._fed:.3f} s "
                                      f"(watchdog_timeout = {self.options.watchdog_timeout:g} s)")
            elif now - self.next_time() > self.options.max_lateness:
                self._begin_ramp(now, f"pulse {now - self.next_time():.3f} s late (max_lateness = "
                                      f"{self.options.max_lateness:g} s)")
        due = self.next_time()
        if self._pending is not None and due >= self._pending[1] - 1e-9:  # the splice
            (self._schedule, self._origin), self._index = self._pending, 0
            self._pending, self.state = None, "running"
            due = self.next_time()
        if self.state == "running" and self._index >= self._schedule.values.shape[1]:
            self.state, self._hold = "holding", self._schedule.hold
            self._hold_until = due + self.options.hold_after_end
        if self.state == "holding" and due >= self._hold_until - 1e-9 and self._pending is None:
            self._begin_ramp(now, "program ended")
            due = self.next_time()
        if self.state == "running":
            values = self._schedule.values[:, self._index]
        elif self.state == "holding":
            values = self._hold
        else:
            start, done = self._ramp
            done += 1
            values = start * max(0.0, 1.0 - done / self.options.ramp_pulses)
            self._ramp = (start, done)
        index = self._index
        self._index += 1
        self._last_sent = due
        self.last = np.array(values, dtype=float)
        widths, currents, drives = _outputs(self.calibration, self.last)
        pulse = Pulse(time=due, index=index, state=self.state, values=tuple(self.last),
                      pulse_width=tuple(widths), current=tuple(currents), drives=tuple(drives),
                      message=self.message)
        if self.state == "ramping" and not self.last.any():
            self.state = "idle"
        return pulse
