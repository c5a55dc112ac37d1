"""Stimulator channels: calibration, recruitment curves and their inverse, the calibration file.

Each channel modulates one quantity q (pulse width [s] or current [A]; the other is fixed). Its
recruitment curve u = R(q) is 0 up to ``threshold``, rises to 1 at ``saturation`` (linear, or a
logistic normalised to pass through both points) and stays 1 beyond. The inverse curve
(:meth:`ChannelCalibration.stimulation`) maps a drive to q; drives at or below ``deadband`` give
no pulse (q = 0). ``max_pulse_width``, ``max_current`` are hard limits and ``max_step`` bounds
the change of q from one pulse to the next. Every value is also checked against a plausible
physical range (:data:`PHYSICAL_LIMITS`), so a value typed in the device's units (400 for
400 us) is refused with a sentence naming the unit instead of being taken as 400 s.
"""

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError

MUSCLES = ("flexor", "extensor")
MODULATIONS = ("pulse_width", "current")
SHAPES = ("linear", "sigmoid")

#: Plausible physical ranges of a stimulation pulse, per quantity: (unit, largest value, that value
#: in the device's usual unit, an example). A value beyond is refused, not clipped: most often it
#: was typed in microseconds or milliamperes (``max_pulse_width: 400`` is 400 s, not 400 us).
PHYSICAL_LIMITS = {
    "pulse_width": ("s", 1e-3, "1 ms", "400 us is 400.0e-6"),
    "current": ("A", 0.15, "150 mA", "40 mA is 0.040"),
}
#: The calibration fields in the unit of a quantity (the modulated one for threshold, saturation,
#: max_step).
_QUANTITY_OF = {"pulse_width": "pulse_width", "max_pulse_width": "pulse_width",
                "current": "current", "max_current": "current"}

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
        for key in ("threshold", "saturation", "max_step", *_QUANTITY_OF):
            quantity = _QUANTITY_OF.get(key, self.modulation)
            unit, largest, in_device_units, example = PHYSICAL_LIMITS[quantity]
            if getattr(self, key) > largest:
                raise InvalidInputError(
                    f"{where}: {key} = {getattr(self, key):g} {unit} is beyond the plausible "
                    f"{largest:g} {unit} ({in_device_units}) of a stimulation pulse's {quantity}: "
                    f"{quantity.replace('_', ' ')}s are in {'seconds' if unit == 's' else 'amperes'}"
                    f" ({example})")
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

    def ramp(self, q, pulses):
        """The values of a ramp to zero from modulated value ``q`` in ``pulses`` pulses: the
        recruited drive falls linearly (u_k = u_0 (1 - k / pulses)), so every pulse before the
        last lies above the threshold and its charge between the threshold's and the start's;
        the last is 0."""
        start = float(self.recruitment(q)) if q > 0.0 else 0.0
        drives = start * (1.0 - np.arange(1, pulses + 1) / pulses)
        return np.asarray(self.stimulation(drives), dtype=float)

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
            top = float(channel.stimulation(channel.max_drive))
            step = 0.0
            for start in np.linspace(top, 0.05 * top, 20):  # every start up to the limit
                values = np.concatenate([[start], channel.ramp(start, options.ramp_pulses)])
                step = max(step, float(np.abs(np.diff(values)).max()))
            if step > channel.max_step * (1 + 1e-12):
                raise InvalidInputError(
                    f"channel {channel.name!r}: ramp_down_time = {options.ramp_down_time:g} s "
                    f"gives {options.ramp_pulses} pulses at {options.frequency:g} Hz, a step of "
                    f"{step:g} on the ramp from its limit, beyond max_step = {channel.max_step:g}")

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


