"""The stimulator's safety logic on any clock: programs in, pulses out, every stop a ramp to zero.

A program is converted whole (:mod:`.design`) and refused whole, with a sentence, if any pulse
would exceed a limit or a step bound (never clipped). Stop, a refused, stale or late program, a
dead upstream (nothing fed to the watchdog for ``watchdog_timeout``) and a pulse more than
``max_lateness`` late ramp every channel to zero within ``ramp_down_time``: the ramp lowers each
muscle's recruited drive in proportion (flexor and extensor keep their ratio, so their torques
stay balanced), so every ramp pulse's charge lies between the last pulse's and the motor
threshold's, then the explicit zero. After a program's end its final posture's pulses hold (the
model's hold, co-contraction; with a :class:`~.hold.StimulatedHold` balanced on the measured
joint angle) until told otherwise (``hold_after_end`` = 0) or for ``hold_after_end``, then the
same ramp. A late pulse is sent late, never skipped, so the step bound
holds for what is delivered.
"""

import math
from dataclasses import dataclass

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.outputs.stimulation.design import pulse_outputs

#: (unit, low, high) of every :class:`StimulationOptions` field (the node's descriptors).
OPTION_RANGES = {
    "frequency": ("Hz", 1.0, 100.0),
    "ramp_down_time": ("s", 0.005, 10.0),
    "hold_after_end": ("s", 0.0, 600.0),
    "watchdog_timeout": ("s", 0.01, 10.0),
    "max_start_delay": ("s", 0.0, 10.0),
    "max_start_ahead": ("s", 0.0, 60.0),
    "max_lateness": ("s", 0.001, 1.0),
}
#: Stimulator events (the node's StimulationStatus.event): a program's first pulse sent, its
#: last (the final posture holds), a ramp to zero begun (the reason in the message), a program
#: refused, the arm step, and every channel at zero (the explicit zero command sent).
EVENTS = ("armed", "disarmed", "started", "ended", "stopped", "refused", "off")


@dataclass(frozen=True)
class StimulationOptions:
    """Timing of the stimulator (ranges in :data:`OPTION_RANGES`).

    Attributes:
        frequency: pulse rate [Hz] (40 Hz: fused contractions of most muscles).
        ramp_down_time: every channel reaches zero within this time of a stop [s].
        hold_after_end: the final posture's pulses hold this long after a program, then ramp;
            0: until told otherwise (a stop, the next program, the watchdog, disarming) [s].
        watchdog_timeout: ramp down when upstream has been silent this long [s].
        max_start_delay: a program whose t = 0 is longer ago than this at arrival is stale [s].
        max_start_ahead: a program whose t = 0 lies further ahead than this is refused [s].
        max_lateness: ramp down when a pulse is this late (the node cannot keep time) [s].
    """

    frequency: float = 40.0
    ramp_down_time: float = 0.25
    hold_after_end: float = 0.0
    watchdog_timeout: float = 0.5
    max_start_delay: float = 0.1
    max_start_ahead: float = 5.0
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
    """The stimulator's safety logic on any clock (seconds): arm, load programs, send pulses in
    sequence, hold the final posture, ramp to zero on stop, refusal, stale program, watchdog or
    lateness, and report each event.

    Nothing is stimulated before :meth:`arm`. The caller calls :meth:`pulse` at (or after)
    :meth:`next_time` and sends what it returns; :meth:`feed` whenever upstream shows life;
    :meth:`take_events` for what happened since ((event, program_id, message) with event one of
    :data:`EVENTS`)."""

    def __init__(self, calibration, options=StimulationOptions(), armed=False, hold=None):
        calibration.check_ramp(options)
        self.calibration, self.options = calibration, options
        self.hold = hold  # a StimulatedHold (the posture held on the measured angle) or None
        self.state = "idle"
        self.message = ""
        self.armed = bool(armed)
        self.program_id = ""  # the program being stimulated (or held, or ramped from)
        self.last = np.zeros(len(calibration.channels))  # values last delivered
        self._fed = None
        self._schedule = None
        self._origin = 0.0  # time of pulse index 0 of the current phase
        self._index = 0
        self._ramp = None  # (C x ramp_pulses values, pulses done) while ramping
        self._hold_until = 0.0
        self._pending = None  # (schedule, start, program_id) of a program spliced in at its start
        self._last_sent = -math.inf  # when the last pulse was due
        self._events = []
        self.refused = 0

    # -- events and the arm step ------------------------------------------------------------------
    def _event(self, event, message="", program_id=None):
        self._events.append((event, self.program_id if program_id is None else program_id,
                             message))

    def take_events(self):
        """The events since the last call, oldest first: (event, program_id, message)."""
        events, self._events = self._events, []
        return events

    def arm(self, now):
        """Allow stimulation (a program is still needed to start it)."""
        if not self.armed:
            self.armed = True
            self._event("armed", "armed: programs are stimulated from now on", "")

    def disarm(self, now, reason="disarmed"):
        """Forbid stimulation: ramp every channel to zero if stimulating; programs are refused."""
        was = self.armed
        self.armed = False
        self.stop(now, reason)
        if was:
            self._event("disarmed", f"{reason}: programs are refused until armed again", "")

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

    def _hold_length(self):
        return math.inf if self.options.hold_after_end == 0.0 else self.options.hold_after_end

    def _hold_end(self):
        """When the running phase's final-posture pulses end (running or holding)."""
        if self.state == "holding":
            return self._hold_until
        return (self._origin + self._schedule.values.shape[1] * self.options.period
                + self._hold_length())

    def values_before(self, instant):
        """The values last delivered before a program starting at ``instant`` takes over (a
        splice into the running or holding phase; otherwise the values last delivered)."""
        if self.state not in ("running", "holding") or instant <= self.next_time() + 1e-9:
            return self.last
        if self.state == "holding" and self.hold is not None:  # balanced on the measurement
            return self.last
        index = int(round((self._last_before(instant) - self._origin) / self.options.period))
        if index < self._index:
            return self.last
        if self.state == "running" and index < self._schedule.values.shape[1]:
            return self._schedule.values[:, index]
        return self._schedule.hold

    def check_start(self, start, now):
        """Refuse (InvalidInputError) a program that may not start: not armed, its t = 0 too
        far in the past (stale: a late joiner never stimulates an old program) or too far
        ahead. Nothing changes."""
        if not self.armed:
            raise InvalidInputError("stimulation is not armed: nothing is stimulated until the "
                                    "arm step (service ~/arm with data: true)")
        delay = now - start
        if delay > self.options.max_start_delay:
            raise InvalidInputError(
                f"program is stale: its t = 0 was {delay:.3f} s ago at arrival, beyond "
                f"max_start_delay = {self.options.max_start_delay:g} s")
        if -delay > self.options.max_start_ahead:
            raise InvalidInputError(
                f"program starts {-delay:.3f} s ahead, beyond max_start_ahead = "
                f"{self.options.max_start_ahead:g} s")

    def load(self, schedule, start, now, earliest=None, program_id=""):
        """Run ``schedule`` from ``start`` (its t = 0), received at ``now``; a program whose
        start has passed (or lies before ``earliest``, e.g. the end of its conversion) starts
        late, never in its middle (and at least half a period after the last pulse sent).
        Refused (InvalidInputError, a "refused" event, and a ramp if stimulating) when not
        armed, stale, too far ahead or if its first pulse steps too far from the last one. While
        a program runs or holds, one that starts later is spliced in: the running one goes on
        until that start (as the plant does with programs stamped ahead, such as closed-loop
        replans), its last pulse at least half a period before it; one that starts after the
        running one's hold ends is refused (it would stretch the hold, or meet a ramp)."""
        begin = max(float(start), now if earliest is None else max(now, earliest),
                    self._last_sent + 0.5 * self.options.period)  # no doublet
        splice = self.state in ("running", "holding") and begin > self.next_time() + 1e-9
        try:
            self.check_start(start, now)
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
            self.refuse(now, str(error), program_id)
            raise
        self._fed = now if self._fed is None else max(self._fed, now)  # a program is life too
        if splice:
            self._pending = (schedule, begin, program_id)
            return
        self._pending = None
        self._schedule, self._origin, self._index = schedule, begin, 0
        self.state, self.message, self._ramp = "running", "", None
        self.program_id = program_id

    def refuse(self, now, reason, program_id="", stop=True):
        """A program refused (by this logic or its conversion): a "refused" event, and a ramp to
        zero if stimulating (unless ``stop`` is false: a program dropped after a stop, while a
        later one may run)."""
        self.refused += 1
        self._event("refused", f"program refused: {reason}", program_id)
        if stop:
            self.stop(now, f"program refused: {reason}")

    def stop(self, now, reason):
        """Ramp every channel to zero within ramp_down_time (nothing to do while idle)."""
        if self.state == "ramping":
            return
        if self.state == "idle":
            self.message = reason
            return
        self._begin_ramp(now, reason)

    def _begin_ramp(self, now, reason):
        due = self.next_time()
        self._pending = None
        self._origin, self._index = (due if due is not None else now), 0
        self.state, self.message = "ramping", reason
        pulses = self.options.ramp_pulses
        self._ramp = (np.array([channel.ramp(q, pulses) for channel, q in
                                zip(self.calibration.channels, self.last)]).reshape(-1, pulses), 0)
        self._schedule = None
        self._event("stopped", reason)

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
            (self._schedule, self._origin, program_id), self._index = self._pending, 0
            if program_id != self.program_id:
                self._event("stopped", "superseded by the next program")
            self.program_id, self._pending, self.state = program_id, None, "running"
            due = self.next_time()
        if self.state == "running" and self._index >= self._schedule.values.shape[1]:
            self.state, self._hold = "holding", self._schedule.hold
            self._hold_until = due + self._hold_length()
            if self.hold is not None:
                self.hold.start(self._schedule.final_theta)
            self._event("ended", "program ended: holding the final posture "
                        + ("until told otherwise" if math.isinf(self._hold_length()) else
                           f"for {self.options.hold_after_end:g} s"))
        if self.state == "holding" and due >= self._hold_until - 1e-9 and self._pending is None:
            self._begin_ramp(now, "program ended")
            due = self.next_time()
        if self.state == "running":
            values = self._schedule.values[:, self._index]
            if self._index == 0:
                self._event("started", "first pulse of the program sent")
        elif self.state == "holding":
            values = (self._hold if self.hold is None
                      else self.hold.values(due, self._hold, self.last))
        else:
            ramp, done = self._ramp
            values = ramp[:, min(done, ramp.shape[1] - 1)]
            self._ramp = (ramp, done + 1)
        index = self._index
        self._index += 1
        self._last_sent = due
        self.last = np.array(values, dtype=float)
        widths, currents, drives = pulse_outputs(self.calibration, self.last)
        pulse = Pulse(time=due, index=index, state=self.state, values=tuple(self.last),
                      pulse_width=tuple(widths), current=tuple(currents), drives=tuple(drives),
                      message=self.message)
        if self.state == "ramping" and not self.last.any():
            self.state = "idle"
            self._event("off", f"every channel at zero ({self.message})")
        return pulse

    def zero(self, now, reason):
        """Stop at once (shutdown): the explicit zero on every channel, as a Pulse to send now."""
        self._pending, self._schedule, self._ramp = None, None, None
        was = self.state
        self.state, self.message = "idle", reason
        self.last = np.zeros(len(self.calibration.channels))
        widths, currents, drives = pulse_outputs(self.calibration, self.last)
        if was != "idle":
            self._event("stopped", reason)
        self._event("off", f"every channel at zero ({reason})")
        return Pulse(time=now, index=0, state="off", values=tuple(self.last),
                     pulse_width=tuple(widths), current=tuple(currents), drives=tuple(drives),
                     message=reason)
