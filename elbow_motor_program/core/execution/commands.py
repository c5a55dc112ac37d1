"""What an executor runs: command programs on the plant clock, spliced one after the other.

One module for "what the plant executes", used by the plant simulator (which executes it) and by
the closed loop (which mirrors it to predict the plant): the same splice, the same hold after a
program, the same interpolation, so a prediction on the nominal model is the plant's own motion.

Convention (the planner's): beta is linear between samples, N[k] holds on [t_k, t_k+1). A
program is in force from its start until the next program's start (a splice: the running one
goes on until then, so beta never steps) or its end; after its end the final posture holds,
beta = its last beta, N = the current c_rest. Before the first program the initial command
holds (N None: c_rest). A streamed command is a two-sample program of mode "stream" (a watchdog:
the hold follows at its end).
"""

from bisect import bisect_right
from collections import OrderedDict
from dataclasses import dataclass, field, replace
import math

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError

#: Command samples closer than this to an integration-step boundary fall on it [s].
KNOT_TOLERANCE = 1e-9
#: Largest program accepted: samples, and seconds (of its span, and of the delay of its start).
MAX_PROGRAM_SAMPLES = 100_000
MAX_PROGRAM_DURATION = 60.0
#: Programs that ended this long before the present are forgotten [s].
HISTORY = 1.0
#: Splices whose dropped programs are kept for withdraw (a refusal comes within a second: a
#: hundred hold updates at most).
DROPPED_KEPT = 256


def validate_commands(commands, max_samples=MAX_PROGRAM_SAMPLES, max_duration=MAX_PROGRAM_DURATION):
    """(t, beta, N) float arrays of a 3 x K command array; raises InvalidInputError unless it
    has 3 rows, 2 <= K <= ``max_samples`` finite samples, strictly increasing times, lasts at
    most ``max_duration`` [s] (t[-1] - t[0]) and starts at most that late (t[0])."""
    try:
        array = np.asarray(commands, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError("commands are not a numeric array") from None
    if array.ndim != 2 or array.shape[0] != 3 or array.shape[1] < 2:
        raise InvalidInputError(
            f"commands have shape {array.shape}; 3 x K (rows t, beta, N) with K >= 2 is required")
    if array.shape[1] > max_samples:
        raise InvalidInputError(
            f"commands have {array.shape[1]} samples; at most {max_samples} are accepted")
    bad = np.flatnonzero(~np.isfinite(array).all(axis=0))
    if bad.size:
        raise InvalidInputError(f"commands hold non-finite values (first at sample {bad[0]})")
    steps = np.diff(array[0])
    if np.any(steps <= 0.0):
        raise InvalidInputError(
            f"command times must increase strictly (sample {int(np.argmax(steps <= 0.0)) + 1})")
    span = array[0, -1] - array[0, 0]
    if span > max_duration:
        raise InvalidInputError(
            f"commands last {span:.6g} s (t[-1] - t[0]); at most {max_duration:g} s are accepted")
    if array[0, 0] > max_duration:
        raise InvalidInputError(
            f"commands start at t[0] = {array[0, 0]:.6g} s; at most {max_duration:g} s after "
            f"their start time are accepted")
    return array[0].copy(), array[1].copy(), array[2].copy()


@dataclass(frozen=True, eq=False)
class CommandProgram:
    """A program on the plant clock: t = 0 at ``start`` [s]; ``times`` [s from its t = 0,
    first 0], ``beta`` [rad] at them, ``n`` [-] per interval (one fewer); ``mode`` "program"
    or "stream"; ``program_id`` names it in reports; ``supersedes`` is the id of the program it
    replaces (None: whatever runs), so an executor refuses it once another source's program
    came in between."""

    start: float
    times: tuple
    beta: tuple
    n: tuple
    mode: str = "program"
    program_id: str = ""
    supersedes: str = None
    knots: list = field(init=False, repr=False)  # absolute sample times

    def __post_init__(self):
        object.__setattr__(self, "knots", [self.start + t for t in self.times])

    @classmethod
    def of(cls, start, commands, program_id="", mode="program", supersedes=None):
        """From a 3 x K command array (rows t, beta, N; N's last sample repeats the last
        interval's and is dropped); t[0] > 0 moves the start."""
        t, beta, n = validate_commands(commands)
        return cls(float(start) + float(t[0]), tuple(float(v) for v in t - t[0]),
                   tuple(float(v) for v in beta), tuple(float(v) for v in n[:-1]), mode,
                   program_id, supersedes)

    @classmethod
    def stream(cls, start, beta, n, timeout=math.inf, program_id=""):
        """A streamed command (beta, N) from ``start``, for ``timeout`` [s] (then the hold)."""
        return cls(float(start), (0.0, float(timeout)), (float(beta), float(beta)), (float(n),),
                   "stream", program_id)

    @property
    def end(self):
        return self.knots[-1]

    def at(self, t):
        """(beta, N) just after ``t`` within the program (start <= t < end)."""
        k = min(max(bisect_right(self.knots, t + KNOT_TOLERANCE) - 1, 0), len(self.n) - 1)
        return self._beta(k, t), self.n[k]

    def _beta(self, k, t):
        a, b = self.knots[k], self.knots[k + 1]
        if b == math.inf:
            return self.beta[k]
        return self.beta[k] + (self.beta[k + 1] - self.beta[k]) * (t - a) / (b - a)


class CommandSchedule:
    """The commands over plant time: ``initial`` (beta, N or None for c_rest) until the first
    program, then the programs as spliced (see the module docstring)."""

    def __init__(self, beta, n=None, c_rest=0.1):
        self.initial = (float(beta), None if n is None else float(n))
        self.c_rest = float(c_rest)
        self.programs = []  # in start order; each in force until the next one's start
        self._starts = []
        # the programs each recent splice dropped (program id -> list), for withdraw
        self._dropped = OrderedDict()

    # -- building ---------------------------------------------------------------------------
    def splice(self, program):
        """``program`` takes over at its start; programs starting at or after it are dropped."""
        keep = bisect_right(self._starts, program.start - 2 * KNOT_TOLERANCE)
        if program.program_id:
            self._dropped[program.program_id] = self.programs[keep:]
            while len(self._dropped) > DROPPED_KEPT:
                self._dropped.popitem(last=False)
        del self.programs[keep:], self._starts[keep:]
        self.programs.append(program)
        self._starts.append(program.start)
        return program

    def copy(self):
        """An independent copy (the programs themselves are immutable)."""
        other = CommandSchedule(self.initial[0], self.initial[1], self.c_rest)
        other.programs, other._starts = list(self.programs), list(self._starts)
        other._dropped = OrderedDict((key, list(value)) for key, value in self._dropped.items())
        return other

    def withdraw(self, program_id):
        """Remove the program ``program_id`` (refused by the executor: it never ran) and the
        programs spliced after it (they continue it: the executor refuses them too); what was
        in force before it goes on, including the programs its splice dropped (a replan
        spliced before the start of the program it replaced: the executor still runs that
        one). Returns the ids removed (none if it is not here)."""
        for i, program in enumerate(self.programs):
            if program.program_id == program_id:
                removed = [p.program_id for p in self.programs[i:]]
                del self.programs[i:], self._starts[i:]
                restored = self._dropped.pop(program_id, [])
                for key in removed:
                    self._dropped.pop(key, None)
                self.programs.extend(restored)
                self._starts.extend(p.start for p in restored)
                return removed
        return []

    def shift(self, program_id, start):
        """The executor started ``program_id`` at ``start`` [s] (late: from its arrival), not
        at its stamp: the program moves there, if it stays between its neighbours' starts."""
        for i, program in enumerate(self.programs):
            if program.program_id == program_id:
                low = self._starts[i - 1] if i > 0 else -math.inf
                high = self._starts[i + 1] if i + 1 < len(self.programs) else math.inf
                if not low < start < high:
                    return False
                self.programs[i] = replace(program, start=float(start))
                self._starts[i] = float(start)
                return True
        return False

    def forget_before(self, t):
        """Drop programs superseded or ended more than HISTORY before ``t`` (the hold after the
        last one stays known)."""
        while len(self.programs) > 1 and self.programs[1].start < t - HISTORY:
            old, successor = self.programs[0], self.programs[1]
            self.initial = ((old.beta[-1], None) if old.end <= successor.start
                            else old.at(successor.start - KNOT_TOLERANCE))
            del self.programs[0], self._starts[0]

    # -- reading ----------------------------------------------------------------------------
    def _index_at(self, t):
        """Index of the program in force (started) just after ``t``, -1 before the first."""
        return bisect_right(self._starts, t + KNOT_TOLERANCE) - 1

    def program_at(self, t):
        """The program whose span holds ``t`` (started, not superseded; maybe ended), or None."""
        i = self._index_at(t)
        return self.programs[i] if i >= 0 else None

    def _hold(self, beta):
        return beta, self.c_rest

    def command_at(self, t):
        """(beta, N) in force just after ``t``."""
        program = self.program_at(t)
        if program is None:
            beta, n = self.initial
            return beta, self.c_rest if n is None else n
        if t >= program.end - KNOT_TOLERANCE:
            return self._hold(program.beta[-1])
        return program.at(t)

    def piece(self, a, b):
        """(beta just after a, beta just before b, N) on [a, b], which holds no knot inside."""
        middle = 0.5 * (a + b)
        program = self.program_at(middle)
        if program is None:
            beta, n = self.initial
            return beta, beta, self.c_rest if n is None else n
        if middle >= program.end:
            beta, n = self._hold(program.beta[-1])
            return beta, beta, n
        k = min(max(bisect_right(program.knots, middle) - 1, 0), len(program.n) - 1)
        return program._beta(k, a), program._beta(k, b), program.n[k]

    def knots_inside(self, a, b):
        """Instants strictly inside (a, b) where the commands change their law: program
        samples within their span, program starts, program ends."""
        found = []
        first = max(self._index_at(a), 0)
        for i in range(first, len(self.programs)):
            program = self.programs[i]
            if program.start >= b - KNOT_TOLERANCE:
                break
            limit = self.programs[i + 1].start if i + 1 < len(self.programs) else math.inf
            knots = program.knots
            low = bisect_right(knots, a + KNOT_TOLERANCE)
            high = bisect_right(knots, min(b, limit) - KNOT_TOLERANCE)
            found.extend(knots[low:high])
            if a + KNOT_TOLERANCE < program.start < b - KNOT_TOLERANCE:
                found.append(program.start)
        return sorted(set(found))

    def mode_at(self, t):
        """"program", "stream", "hold" or "waiting" (holding while a program waits for its
        start)."""
        i = self._index_at(t)
        waiting = i + 1 < len(self.programs)
        if i < 0:
            return "waiting" if waiting else "hold"
        program = self.programs[i]
        if t < program.end - KNOT_TOLERANCE:
            return program.mode
        return "waiting" if waiting else "hold"

    def deadline_in(self, a, b):
        """Whether a streamed command's watchdog deadline (the end of a stream no program
        superseded) falls in the step [a, b)."""
        program = self.program_at(a)
        return (program is not None and program.mode == "stream"
                and a - KNOT_TOLERANCE < program.end <= b - KNOT_TOLERANCE
                and self.program_at(program.end - 2 * KNOT_TOLERANCE) is program)

    @property
    def latest_id(self):
        """The id of the program spliced last (None before any): what a program that continues
        this schedule supersedes."""
        return self.programs[-1].program_id if self.programs else None

    @property
    def end(self):
        """Plant time at which the last program ends (-inf: none)."""
        return self.programs[-1].end if self.programs else -math.inf
