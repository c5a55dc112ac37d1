"""Identification of the model from a recorded movement in a CSV file (no ROS): a lab's
recording of time and joint angle, without the descending commands a bag of this package holds.

The hypothesis is the paper's: the recorded movement is the model's optimal program, the
minimal-effort solution of Sects. 2-3 for some instructions (P0, Pf, P_h) and movement window,
executed from rest to rest. The fit chooses the instructions, the window and a few model
parameters so that the planned theta(t) of the project's one planning path
(:func:`~elbow_motor_program.core.planning.service.plan`, its default grid) matches the measured
angle in least squares; before the window the model rests at P0, after it at Pf.

The parameters that can be fitted (:data:`FIT_PARAMETERS`): ``onset`` (the window's start on
the file's time axis), ``duration`` (t_f), ``p0``, ``pf``, ``p_h`` and the model's ``kappa``
(kappa_f and kappa_e by one factor), ``kappa_f``, ``kappa_e``, ``inertia``, ``c_rest`` and
``viscosity_ratio``; all others are the nominal ones. From the angle alone two exact
symmetries of the model hold, whatever the data (eqs. (2)-(8), (10), (11)):

* kappa -> s kappa with I -> s I: theta(t) unchanged, J scaled by s (the equation of motion
  divided by I holds kappa / I only; B = 0.03 sigma scales with kappa);
* kappa -> s kappa with P_h -> P_h / s and c_rest -> c_rest / s: the co-activation c, the
  activations and N scale by 1/s, the stiffnesses and torques do not.

So kappa and inertia are never identifiable together, and kappa, P_h and c_rest only as
kappa P_h / I and kappa c_rest / I. What the data do not determine is reported
(:attr:`CsvIdentification.notes`): from the singular values of the Jacobian and from the
bootstrap spread.

The default set (:data:`DEFAULT_FIT`) is the window and the postures (onset, duration, P0, Pf)
with P_h and the model given: the fit's cost has local minima, because the optimal program's
bang-bang pulses of N start on grid nodes, and programs one node apart (duration / intervals)
are neighbouring local optima (measured on a 40 deg, 0.4 s, P_h 0.6 movement: minima 0.01 deg
RMS deep, 0.07 deg apart). With kappa or P_h also fitted, the fit moves along the valley they
form with the window only as far as its start lets it (measured: kappa 320 fitted as 222-265,
bootstrap std 14-55, on six noise seeds, from Table 1's 250): such fits are reported, not
trusted.

Model evaluations: a cold solve (what the service answers for the request); the Jacobian's
columns warm-started from the point's program (its local optimum, so they are derivatives,
not jumps between optima). The onset is projected out (variable projection: for each program
the best onset by a scan and Gauss-Newton steps on a 1 ms table of the planned movement).

Uncertainty: a moving-block bootstrap of the residuals (blocks of :data:`BLOCK_SECONDS`, drawn
with replacement and laid end to end: the residuals' correlation within a block is kept), each
replicate ``fit + resampled residuals`` refitted by one Gauss-Newton step linearised at the fit
(``refit=True``: a full nonlinear refit of each replicate). Its std is the spread within the
fitted local optimum; the profile of the cost along the onset (one grid node per step, the
others refitted) shows the neighbouring optima and their delta chi^2, and a note says when one
lies within delta chi^2 = 4 (then the window is uncertain by about a node).

EMG columns (any column besides time and the angle) are not used: the model's u_f, u_e are
motoneuron outputs in [0, 1] of unknown gain to a surface EMG, and the activations' time
constants are Table 1's; a sound use would need a calibration the file does not hold. They are
listed as ignored.

All values are SI (rad, s); degrees exist only in a column ``angle_deg``, converted on reading.
"""

from dataclasses import dataclass, field
import copy
import csv
import math
from pathlib import Path

import numpy as np

from elbow_motor_program.core.errors import ElbowMotorProgramError, InvalidInputError
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS, ModelParameters
from elbow_motor_program.core.outputs.trajectory import sample_states, states_of
from elbow_motor_program.core.planning.request import MAX_DURATION, MovementRequest
from elbow_motor_program.core.planning.service import check_intervals, plan

#: The time column [s] and the angle columns: radians, or degrees (converted on reading).
TIME_COLUMN, ANGLE_COLUMNS = "time", {"angle": 1.0, "angle_deg": math.pi / 180.0}
#: Fewest samples a file must hold (and at least 3 per fitted parameter).
MIN_SAMPLES = 20
#: Smallest movement fitted: the difference of the end plateaus [rad] (1 deg).
MIN_AMPLITUDE = math.radians(1.0)
#: The planner's grid for the fit: the service's default (compiled by ``make build``). On 40
#: intervals the OCP has neighbouring local optima a warm and a cold solve land in (measured
#: on 40 deg at P_h 0.56-0.84: up to 1.7 deg apart, the planned angle jumping with P_h); on
#: 100 they agree to 1e-4 deg over that range.
INTERVALS = 100
#: Length of a bootstrap block [s] and number of replicates.
BLOCK_SECONDS = 0.05
REPLICATES = 200
#: A parameter is reported as not identifiable when its bootstrap std exceeds this fraction of
#: its value (scale parameters) or when it loads on a direction of the Jacobian whose singular
#: value is below SINGULAR_RATIO of the largest (all in the internal, scaled coordinates).
RELATIVE_STD_LIMIT = 0.5
SINGULAR_RATIO = 1e-3

#: name -> (unit, coordinate: "log" for positive scale parameters, "linear" otherwise, what).
FIT_PARAMETERS = {
    "onset": ("s", "linear", "start of the movement window (the program's t = 0) on the file's time axis"),
    "duration": ("s", "log", "the movement window t_f"),
    "p0": ("rad", "linear", "initial posture P0"),
    "pf": ("rad", "linear", "final posture Pf"),
    "p_h": ("-", "linear", "pulse height P_h, the bound of N in (11)"),
    "kappa": ("N*m/rad", "log", "kappa_f and kappa_e scaled by one factor (the value: kappa_f)"),
    "kappa_f": ("N*m/rad", "log", PARAMETER_SPECS["kappa_f"].description),
    "kappa_e": ("N*m/rad", "log", PARAMETER_SPECS["kappa_e"].description),
    "inertia": ("kg*m^2", "log", PARAMETER_SPECS["inertia"].description),
    "c_rest": ("-", "log", PARAMETER_SPECS["c_rest"].description),
    "viscosity_ratio": ("s", "log", PARAMETER_SPECS["viscosity_ratio"].description),
}
DEFAULT_FIT = ("onset", "duration", "p0", "pf")
#: Forward-difference steps of the Jacobian in the internal coordinates (s, log, rad, -).
STEPS = {"onset": 1e-3, "p0": 1e-3, "pf": 1e-3, "p_h": 2e-3}
LOG_STEP = 2e-3
#: Durations the fit starts from, as factors of the one estimated from the rise time.
START_SCALES = (1.0,)
#: Start value of a fitted P_h without one given; evaluations of a nonlinear bootstrap refit.
P_H_START = 0.7
REFIT_NFEV = 12
#: The onset profile: steps of one grid interval on each side (at most), evaluations per
#: refit, where a side stops (delta chi^2), and the level of the range reported (1: one sigma).
PROFILE_STEPS = 6
PROFILE_NFEV = 20
PROFILE_STOP = 4.0
PROFILE_LEVEL = 1.0


class FitFailure(ElbowMotorProgramError):
    """The planner found no program to compare with the data."""


@dataclass(frozen=True)
class AngleRecording:
    """A recorded movement: ``time`` [s] and ``theta`` [rad], from ``path``'s ``angle_column``;
    ``ignored`` names the file's other columns (not used)."""

    time: np.ndarray
    theta: np.ndarray
    path: str
    angle_column: str
    ignored: tuple = ()


def read_angle_csv(path, params=ModelParameters()):
    """The :class:`AngleRecording` of CSV file ``path``: a header row naming ``time`` [s] and
    ``angle`` [rad] or ``angle_deg`` [deg]; raises InvalidInputError with one sentence naming
    the problem (missing column, a value that is not a finite number, time not increasing, too
    few samples, an angle outside the joint range)."""
    path = Path(path)
    try:
        with open(path, newline="") as stream:
            rows = list(csv.reader(stream))
    except OSError as error:
        raise InvalidInputError(f"{path}: cannot read it: {error.strerror}") from None
    except (UnicodeDecodeError, csv.Error) as error:
        raise InvalidInputError(f"{path}: not a CSV text file ({error})") from None
    rows = [row for row in rows if any(cell.strip() for cell in row)]
    if not rows:
        raise InvalidInputError(f"{path} is empty; a header row with the columns time [s] and "
                                f"angle [rad] (or angle_deg [deg]) is required")
    header = [cell.strip() for cell in rows[0]]
    angles = [name for name in header if name in ANGLE_COLUMNS]
    if TIME_COLUMN not in header or len(angles) != 1:
        missing = "time" if TIME_COLUMN not in header else (
            "an angle (angle [rad] or angle_deg [deg])" if not angles else None)
        problem = (f"has no column {missing}" if missing else
                   "has both angle and angle_deg; give one")
        raise InvalidInputError(f"{path}: the header row ({', '.join(header) or 'empty'}) "
                                f"{problem}")
    for name in (TIME_COLUMN, angles[0]):
        if header.count(name) > 1:
            raise InvalidInputError(f"{path}: the header names the column {name} twice")
    columns = [header.index(TIME_COLUMN), header.index(angles[0])]
    values = np.empty((len(rows) - 1, 2))
    for line, row in enumerate(rows[1:], start=2):
        for j, (index, name) in enumerate(zip(columns, (TIME_COLUMN, angles[0]))):
            cell = row[index].strip() if index < len(row) else ""
            try:
                number = float(cell)
            except ValueError:
                number = None
            if number is None or not math.isfinite(number):
                what = "is empty" if not cell else f"is {cell!r}, not a finite number"
                raise InvalidInputError(f"{path}: row {line}, column {name} {what} (nothing is "
                                        f"filled in or dropped: remove or repair the row)")
            values[line - 2, j] = number
    time, theta = values[:, 0], values[:, 1] * ANGLE_COLUMNS[angles[0]]
    if len(time) < MIN_SAMPLES:
        raise InvalidInputError(f"{path} holds {len(time)} samples; at least {MIN_SAMPLES} are "
                                f"required")
    steps = np.diff(time)
    if (steps <= 0).any():
        k = int(np.argmax(steps <= 0))
        raise InvalidInputError(f"{path}: time is not increasing at row {k + 3} ({time[k + 1]:g} s "
                                f"after {time[k]:g} s)")
    unit, scale = ("deg", 180.0 / math.pi) if angles[0] == "angle_deg" else ("rad", 1.0)
    outside = (theta < params.theta_min) | (theta > params.theta_max)
    if outside.any():
        k = int(np.argmax(outside))
        raise InvalidInputError(
            f"{path}: row {k + 2}, {angles[0]} = {theta[k] * scale:g} {unit} is outside the "
            f"model's joint range [{params.theta_min * scale:g}, {params.theta_max * scale:g}] "
            f"{unit} (constraint (9): 0 at full extension, flexion positive)")
    ignored = tuple(name for name in header if name not in (TIME_COLUMN, angles[0]))
    return AngleRecording(time.copy(), theta.copy(), str(path), angles[0], ignored)


@dataclass(frozen=True)
class CsvIdentification:
    """The fit of a recorded movement: per fitted parameter (``names``) its value, bootstrap
    standard deviation and start value (SI units); the residuals' RMS [rad], the number of
    samples, planner solves and replicates, the fitted program and what the data do not
    determine (``notes``, sentences)."""

    names: tuple
    values: np.ndarray
    std: np.ndarray
    start: np.ndarray
    rms: float
    samples: int
    solves: int
    replicates: int
    block: int
    program: object
    fitted_theta: np.ndarray
    nominal: ModelParameters
    notes: tuple = ()
    ignored: tuple = ()
    refit: bool = False
    singular_ratio: float = 1.0
    replicate_values: np.ndarray = field(default=None, repr=False)
    #: The onset profile: (onsets [s], delta chi^2, values: points x parameters), or None.
    profile: tuple = field(default=None, repr=False)

    def profile_line(self):
        """The onset profile in one line: onset [s] (delta chi^2) per point, or None."""
        if self.profile is None:
            return None
        onsets, delta, _ = self.profile
        return ", ".join(f"{o:.4f} ({d:.2g})" for o, d in zip(onsets, delta))

    def profile_range(self, name):
        """(low, high) of ``name`` over the profile points within delta chi^2 <= 1, or None."""
        if self.profile is None:
            return None
        _, delta, values = self.profile
        within = values[delta <= PROFILE_LEVEL, self.names.index(name)]
        return float(within.min()), float(within.max())

    def value(self, name):
        return float(self.values[self.names.index(name)])

    def std_of(self, name):
        return float(self.std[self.names.index(name)])

    def to_dict(self, recording=None):
        """JSON-ready summary in SI units (with the data and fitted angle of ``recording``)."""
        data = {"parameters": {name: {"value": float(v), "std": _finite(sd), "start": float(s0),
                                      "unit": FIT_PARAMETERS[name][0],
                                      "profile": self.profile_range(name)}
                               for name, v, sd, s0 in zip(self.names, self.values, self.std,
                                                          self.start)},
                "rms_rad": self.rms, "samples": self.samples, "solves": self.solves,
                "bootstrap": {"replicates": self.replicates, "block_samples": self.block,
                              "refit": self.refit},
                "notes": list(self.notes), "ignored_columns": list(self.ignored),
                "nominal": self.nominal.as_dict(),
                "request": {"p0": self.program.request.p0, "pf": self.program.request.pf,
                            "p_h": self.program.request.p_h,
                            "duration": self.program.request.duration},
                "cost": self.program.cost}
        if recording is not None:
            data.update(time=recording.time.tolist(), angle=recording.theta.tolist(),
                        fitted_angle=self.fitted_theta.tolist())
        return data

    def lines(self, degrees=False):
        """One line per parameter: value +- std, unit, start value (angles in degrees with
        ``degrees``, labelled)."""
        rows = []
        for name, value, std, start in zip(self.names, self.values, self.std, self.start):
            unit = FIT_PARAMETERS[name][0]
            if degrees and unit == "rad":
                value, std, start, unit = (math.degrees(value), math.degrees(std),
                                           math.degrees(start), "deg")
            rows.append(f"{name:16s} {value:12.6g} +- {std:.2g} {unit:8s} (start {start:.6g})")
        return rows


def _finite(value):
    return float(value) if math.isfinite(value) else None


def check_fit_names(names):
    """``names`` as a tuple of :data:`FIT_PARAMETERS` (InvalidInputError names an unknown or
    repeated one, or kappa with kappa_f/kappa_e)."""
    names = tuple(names)
    for name in names:
        if name not in FIT_PARAMETERS:
            raise InvalidInputError(f"{name!r} is not a parameter the fit offers; choose from "
                                    f"{', '.join(FIT_PARAMETERS)}")
    if len(set(names)) != len(names):
        raise InvalidInputError(f"a parameter is named twice in {', '.join(names)}")
    if "kappa" in names and ({"kappa_f", "kappa_e"} & set(names)):
        raise InvalidInputError("kappa scales kappa_f and kappa_e together; fit it or them, "
                                "not both")
    if not names:
        raise InvalidInputError("no parameter to fit")
    return names


#: Spacing of the table of the planned movement the data are compared with [s]: the program
#: continued between its samples by the planner's own transcription (sample_states), then
#: cubic Hermite interpolation in theta and theta_dot.
TABLE_STEP = 0.001
#: Onsets scanned around the current one when a program changes (variable projection) [s].
ONSET_SCAN = 0.03


@dataclass(frozen=True)
class _Curve:
    """A planned movement tabulated for comparison with the data."""

    program: object
    request: MovementRequest
    params: ModelParameters
    tau: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray

    def at(self, times):
        """(theta, theta_dot) at ``times`` [s from the window's start]: rest at P0 before the
        window, at Pf after it."""
        tau, step = self.tau, self.tau[1] - self.tau[0]
        theta = np.where(times <= 0.0, self.request.p0, self.request.pf).astype(float)
        rate = np.zeros_like(theta)
        inside = (times > 0.0) & (times < tau[-1])
        if inside.any():
            x = times[inside]
            k = np.minimum((x / step).astype(int), len(tau) - 2)
            s = (x - tau[k]) / step
            y0, y1 = self.theta[k], self.theta[k + 1]
            m0, m1 = self.theta_dot[k] * step, self.theta_dot[k + 1] * step
            h00, h10 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s
            h01, h11 = -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
            theta[inside] = h00 * y0 + h10 * m0 + h01 * y1 + h11 * m1
            d00, d10 = 6 * s ** 2 - 6 * s, 3 * s ** 2 - 4 * s + 1
            d01, d11 = -6 * s ** 2 + 6 * s, 3 * s ** 2 - 2 * s
            rate[inside] = (d00 * y0 + d10 * m0 + d01 * y1 + d11 * m1) / step
        return theta, rate


class _Model:
    """The planned angle at the recording's times for the fitted parameters (internal
    coordinates: log for scale parameters), planned through the service's plan(): a cold
    solve (what the service answers), or warm-started from a program (``branch``: the
    Jacobian follows the local optimum of the point it differentiates). Solves are cached."""

    def __init__(self, recording, names, nominal, guess, intervals):
        self.t, self.measured = recording.time, recording.theta
        self.names, self.nominal, self.intervals = names, nominal, intervals
        self.guess = dict(guess)
        self.coordinates = [FIT_PARAMETERS[name][1] for name in names]
        self.solves, self.failures = 0, 0
        self._curves = {}
        t = recording.time
        self.onset_bounds = (t[0] - (t[-1] - t[0]), t[-1])

    def with_data(self, measured):
        """The same model (and cache of solves) compared with other data."""
        other = copy.copy(self)
        other.measured = measured
        return other

    def internal(self, values):
        return np.array([math.log(v) if c == "log" else float(v)
                         for v, c in zip(values, self.coordinates)])

    def external(self, x):
        return np.array([math.exp(v) if c == "log" else float(v)
                         for v, c in zip(x, self.coordinates)])

    def setting(self, x):
        """(request, params, onset) of internal vector ``x``."""
        values = dict(self.guess)
        values.update(zip(self.names, self.external(x)))
        changes = {}
        if "kappa" in self.names:
            changes.update(kappa_f=values["kappa"],
                           kappa_e=self.nominal.kappa_e * values["kappa"] / self.nominal.kappa_f)
        for name in ("kappa_f", "kappa_e", "inertia", "c_rest", "viscosity_ratio"):
            if name in self.names:
                changes[name] = values[name]
        params = self.nominal.replace(**changes) if changes else self.nominal
        request = MovementRequest(values["p0"], values["pf"], values["p_h"], values["duration"])
        return request, params, values["onset"]

    def curve(self, x, branch=None):
        """The :class:`_Curve` of ``x`` (None if the planner found no verified program)."""
        request, params, _ = self.setting(x)
        key = (request, params, None if branch is None else id(branch.program))
        if key not in self._curves:
            if len(self._curves) > 512:
                self._curves.clear()
            program = plan(request, params, intervals=self.intervals,
                           warm_start=None if branch is None else branch.program)
            self.solves += 1
            if not program.success and branch is not None:
                self._curves[key] = self.curve(x)
                return self._curves[key]
            if not program.success:
                self.failures += 1
                self._curves[key] = None
                return None
            count = max(int(math.ceil(request.duration / TABLE_STEP)), program.intervals)
            tau = np.linspace(0.0, request.duration, count + 1)
            states = sample_states(program.commands(), states_of(program), tau, params)
            self._curves[key] = _Curve(program, request, params, tau, states[0], states[1])
        return self._curves[key]

    def best_onset(self, curve, around, scan=True):
        """The onset that fits ``curve`` best to the data (variable projection): a scan of
        +-ONSET_SCAN around ``around`` in TABLE_STEP steps, then Gauss-Newton steps."""
        low, high = self.onset_bounds
        if scan:
            candidates = np.clip(around + np.arange(-ONSET_SCAN, ONSET_SCAN + 1e-12, TABLE_STEP),
                                 low, high)
            costs = [np.sum((curve.at(self.t - o)[0] - self.measured) ** 2) for o in candidates]
            onset = float(candidates[int(np.argmin(costs))])
        else:
            onset = float(around)
        for _ in range(6):
            theta, rate = curve.at(self.t - onset)
            curvature = float(np.sum(rate ** 2))
            if curvature <= 0:
                break
            step = float(np.sum((theta - self.measured) * rate)) / curvature  # d/d onset = -rate
            onset = min(max(onset + step, low), high)
            if abs(step) < 1e-9:
                break
        return onset

    def theta(self, x, branch=None):
        """Planned theta at the recording's times (None if the planner found no program)."""
        curve = self.curve(x, branch)
        if curve is None:
            return None
        return curve.at(self.t - self.setting(x)[2])[0]


def _initial_guess(recording, nominal, intervals, given):
    """Start values: P0, Pf from the median of the first and last 5 % of the samples, the
    window from the 10 %-90 % rise time of the data against that of a planned movement."""
    t, theta = recording.time, recording.theta
    edge = max(3, len(t) // 20)
    p0, pf = float(np.median(theta[:edge])), float(np.median(theta[-edge:]))
    if abs(pf - p0) < MIN_AMPLITUDE:
        raise InvalidInputError(
            f"{recording.path}: the angle at the end ({math.degrees(pf):.3g} deg, median of the "
            f"last {edge} samples) differs from the start ({math.degrees(p0):.3g} deg) by less "
            f"than {math.degrees(MIN_AMPLITUDE):g} deg: no movement to fit")
    guess = {"p0": p0, "pf": pf, "p_h": given.get("p_h", 1.0)}
    progress = (theta - p0) / (pf - p0)
    t10 = t[int(np.argmax(progress >= 0.1))]
    t90 = t[int(np.argmax(progress >= 0.9))]
    rise = max(t90 - t10, 2 * float(np.median(np.diff(t))))
    duration = min(max(2.5 * rise, 0.1), MAX_DURATION / 2)
    params = nominal
    for name in ("kappa_f", "kappa_e", "inertia", "c_rest", "viscosity_ratio"):
        if name in given:
            params = params.replace(**{name: given[name]})
    program = plan(MovementRequest(p0, pf, guess["p_h"], duration), params, intervals=intervals)
    share = (program.theta - p0) / (pf - p0)
    if program.success:
        grid = program.t
        r10, r90 = np.interp(0.1, share, grid), np.interp(0.9, share, grid)
        if r90 > r10:
            duration = min(duration * rise / (r90 - r10), MAX_DURATION / 2)
            onset = t10 - r10 * rise / (r90 - r10)
        else:
            onset = t10 - 0.4 * duration
    else:
        onset = t10 - 0.4 * duration
    guess.update(duration=duration, onset=onset, kappa=params.kappa_f, kappa_f=params.kappa_f,
                 kappa_e=params.kappa_e, inertia=params.inertia, c_rest=params.c_rest,
                 viscosity_ratio=params.viscosity_ratio)
    guess.update({name: value for name, value in given.items() if name in guess})
    return guess, program


def _bounds(names, recording, nominal, model):
    low, high = [], []
    t = recording.time
    span = t[-1] - t[0]
    for name in names:
        if name == "onset":
            lo, hi = t[0] - span, t[-1]
        elif name == "duration":
            lo, hi = 0.05, MAX_DURATION / 2
        elif name in ("p0", "pf"):
            lo, hi = nominal.theta_min, nominal.theta_max
        elif name == "p_h":
            lo, hi = 0.02, 1.0
        else:
            spec = PARAMETER_SPECS["kappa_f" if name == "kappa" else name]
            lo, hi = max(spec.low, 1e-6), spec.high
        low.append(lo)
        high.append(hi)
    return model.internal(low), model.internal(high)


def _step(name, value, high):
    step = STEPS.get(name, LOG_STEP)
    return -step if value + step > high else step


def _jacobian(model, x, low, high):
    """d theta / d x at the recording's times: forward differences, each warm-started from the
    program of ``x`` (its local optimum); the onset's column from theta_dot."""
    center = model.curve(x)
    base, rate = center.at(model.t - model.setting(x)[2])
    columns = []
    for j, name in enumerate(model.names):
        if name == "onset":
            columns.append(-rate)
            continue
        step = _step(name, x[j], high[j])
        shifted = x.copy()
        shifted[j] += step
        theta = model.theta(shifted, center)
        columns.append(np.zeros_like(base) if theta is None else (theta - base) / step)
    return np.column_stack(columns)


class _Projected:
    """The least-squares problem with the onset projected out (when it is fitted): for the
    other parameters y, the onset that fits the program of y best; theta at the data times."""

    def __init__(self, model, onset):
        self.model, self.onset = model, onset
        self.index = model.names.index("onset") if "onset" in model.names else None
        self.best = (math.inf, onset)
        self.onsets = {}

    def full(self, y, onset=None):
        if self.index is None:
            return np.asarray(y, dtype=float)
        return np.insert(np.asarray(y, dtype=float), self.index,
                         self.onset if onset is None else onset)

    def sub(self, x):
        return np.asarray(x, dtype=float) if self.index is None else np.delete(x, self.index)

    def residual(self, y):
        model = self.model
        x = self.full(y)
        curve = model.curve(x)
        if curve is None:
            return None
        if self.index is not None:
            onset = model.best_onset(curve, self.best[1])
            self.onsets[tuple(y)] = onset
            x = self.full(y, onset)
        r = curve.at(model.t - model.setting(x)[2])[0] - model.measured
        cost = float(r @ r)
        if cost < self.best[0]:
            self.best = (cost, x[self.index] if self.index is not None else self.onset)
        return r

    def jacobian(self, y, low, high):
        """d residual / d y, the onset re-fitted (Gauss-Newton, no scan) at every column."""
        model = self.model
        if self.index is None:
            return _jacobian(model, self.full(y), self.full(low), self.full(high))
        onset = self.onsets.get(tuple(y))
        if onset is None:
            self.residual(y)
            onset = self.onsets[tuple(y)]
        center = model.curve(self.full(y))
        base = center.at(model.t - onset)[0]
        columns = []
        names = [name for name in model.names if name != "onset"]
        for j, name in enumerate(names):
            step = _step(name, y[j], high[j])
            shifted = np.array(y, dtype=float)
            shifted[j] += step
            curve = model.curve(self.full(shifted), center)
            if curve is None:
                columns.append(np.zeros_like(base))
                continue
            moved = model.best_onset(curve, onset, scan=False)
            columns.append((curve.at(model.t - moved)[0] - base) / step)
        return np.column_stack(columns)

    def solve(self, y0, low, high, max_nfev):
        from scipy.optimize import least_squares
        failed = np.full(len(self.model.measured), 10.0)

        def residual(y):
            r = self.residual(y)
            return failed if r is None else r

        def jacobian(y):
            if self.model.curve(self.full(y)) is None:
                return np.zeros((len(failed), len(y)))
            return self.jacobian(y, low, high)

        result = least_squares(residual, y0, jac=jacobian, bounds=(low, high), x_scale="jac",
                               max_nfev=max_nfev, xtol=1e-8, ftol=1e-10, gtol=1e-10)
        y = result.x
        onset = self.onsets.get(tuple(y), self.onset)
        return self.full(y, onset), float(result.cost * 2)


def _onset_profile(model, x, cost, low, high):
    """The profile of the cost along the onset: the onset held at steps of one grid interval
    (duration / intervals: the planner's pulses start on grid nodes, and neighbouring nodes give
    neighbouring local optima of the fit) on both sides of the fit, the other parameters
    refitted from the neighbouring point, until delta chi^2 = (cost - best) / sigma^2 exceeds
    PROFILE_STOP. Returns (x of the best point found, its cost, (onsets, delta chi^2, values))."""
    names = model.names
    index = names.index("onset")
    sub = [name for name in names if name != "onset"]
    n = len(model.measured)
    sigma2 = max(cost / max(n - len(names), 1), 1e-16)
    step = model.setting(x)[0].duration / model.intervals
    points = [(x.copy(), cost)]
    duration = names.index("duration") if "duration" in names else None
    for direction in (-1.0, 1.0):
        current = x.copy()
        for k in range(1, PROFILE_STEPS + 1):
            onset = x[index] + direction * k * step
            start = current.copy()
            if duration is not None:  # start from the same window end
                end = model.setting(current)[2] + model.setting(current)[0].duration
                start[duration] = model.internal(
                    [end - onset if name == "duration" else 1.0 for name in names])[duration]
            if not model.onset_bounds[0] <= onset <= model.onset_bounds[1]:
                break
            held = _Model.__new__(_Model)
            held.__dict__.update(model.__dict__)
            held.names = tuple(sub)
            held.coordinates = [FIT_PARAMETERS[name][1] for name in sub]
            held.guess = dict(model.guess, onset=onset)
            problem = _Projected(held, onset)
            y, found = problem.solve(np.delete(start, index), np.delete(low, index),
                                     np.delete(high, index), PROFILE_NFEV)
            model.solves = held.solves
            current = np.insert(y, index, onset)
            points.append((current.copy(), found))
            if k >= 2 and (found - min(c for _, c in points)) / sigma2 > PROFILE_STOP:
                break
    best_x, best_cost = min(points, key=lambda point: point[1])
    order = sorted(points, key=lambda point: point[0][index])
    onsets = np.array([point[0][index] for point in order])
    delta = np.array([(point[1] - best_cost) / sigma2 for point in order])
    values = np.array([model.external(point[0]) for point in order])
    return best_x, best_cost, (onsets, delta, values)


def identify_csv(recording, nominal=ModelParameters(), fit=DEFAULT_FIT, given=None,
                 intervals=INTERVALS, replicates=REPLICATES, refit=False, seed=0, max_nfev=40,
                 starts=START_SCALES, profile_onset=True):
    """The :class:`CsvIdentification` of ``recording`` (an :class:`AngleRecording`): the
    parameters named in ``fit`` (of :data:`FIT_PARAMETERS`) fitted by least squares between
    the planned and the measured angle. ``given``: values (SI) by name: start values of fitted
    parameters, the values of held ones (``p_h`` of the planned movements: default 1; a model
    parameter: instead of ``nominal``'s). Unfitted onset, duration, P0, Pf come from the data.
    ``starts``: the durations the fit starts from, as factors of the one estimated from the
    rise time (the best fit is kept). ``profile_onset``: the profile of the cost along the
    onset (:func:`_onset_profile`), which gives each parameter's range within the noise."""
    names = check_fit_names(fit)
    intervals = check_intervals(intervals)
    given = dict(given or {})
    for name in given:
        if name not in FIT_PARAMETERS:
            raise InvalidInputError(f"{name!r} is not a parameter the fit offers; choose from "
                                    f"{', '.join(FIT_PARAMETERS)}")
    held = {name: value for name, value in given.items()
            if name in ("kappa", "kappa_f", "kappa_e", "inertia", "c_rest", "viscosity_ratio")
            and name not in names}
    if "kappa" in held:
        factor = held.pop("kappa") / nominal.kappa_f
        held.setdefault("kappa_f", nominal.kappa_f * factor)
        held.setdefault("kappa_e", nominal.kappa_e * factor)
    nominal = nominal.replace(**held) if held else nominal
    if len(recording.time) < 3 * len(names):
        raise InvalidInputError(f"{recording.path} holds {len(recording.time)} samples; at "
                                f"least 3 per fitted parameter ({3 * len(names)}) are required")
    guess, _ = _initial_guess(recording, nominal, intervals, given)
    if "p_h" in names and "p_h" not in given:
        guess["p_h"] = P_H_START
    model = _Model(recording, names, nominal, guess, intervals)
    low, high = _bounds(names, recording, nominal, model)
    inset = 1e-6 * (high - low)
    best = None
    for factor in starts:
        values = dict(guess, duration=guess["duration"] * factor)
        if "duration" not in names and factor != 1.0:
            continue
        x0 = np.clip(model.internal([values[name] for name in names]), low + inset, high - inset)
        problem = _Projected(model, float(values["onset"]))
        if problem.index is not None:
            curve = model.curve(x0)
            if curve is not None:
                problem.best = (math.inf, model.best_onset(curve, values["onset"]))
        x, cost = problem.solve(problem.sub(x0), problem.sub(low), problem.sub(high), max_nfev)
        if best is None or cost < best[1]:
            best = (x, cost, x0)
    x, cost, x0 = best
    profile = None
    if profile_onset and "onset" in names and len(names) > 1:
        x, cost, profile = _onset_profile(model, x, cost, low, high)
    theta = model.theta(x)
    profile_notes = []
    if profile is not None:
        onsets, delta, table = profile
        best_index = int(np.argmin(delta))
        close = [k for k in range(len(onsets)) if k != best_index and delta[k] <= PROFILE_STOP]
        if close:
            spread = max(abs(onsets[k] - onsets[best_index]) for k in close)
            profile_notes.append(
                f"the profile along the onset has fits within delta chi^2 = {PROFILE_STOP:g} of "
                f"the best up to {spread * 1000:.1f} ms away (the planner's pulses start on grid "
                f"nodes, neighbouring nodes are neighbouring local optima): the window is "
                f"uncertain by about that, more than the bootstrap std says where it is smaller")
    if theta is None:
        raise FitFailure(f"{recording.path}: the planner found no program at the fitted "
                         f"parameters; the movement does not fit the model")
    measured = recording.theta
    residuals = theta - measured
    jac = _jacobian(model, x, low, high)
    n, p = len(measured), len(names)
    rms = float(math.sqrt(np.mean(residuals ** 2)))
    # which parameters the data determine: singular values of the column-scaled Jacobian
    scale = np.linalg.norm(jac, axis=0)
    scale[scale == 0] = 1.0
    u, s, vt = np.linalg.svd(jac / scale, full_matrices=False)
    ratio = float(s[-1] / s[0]) if s[0] > 0 else 0.0
    notes = list(profile_notes)
    for j in range(p):
        if min(x[j] - low[j], high[j] - x[j]) < 1e-4 * (high[j] - low[j]):
            edge = model.external([low[j] if x[j] - low[j] < high[j] - x[j] else high[j]])[0]
            notes.append(f"{names[j]} ended at its bound {edge:g}: the fit wants it beyond; its "
                         f"std is not a confidence interval")
    # moving-block bootstrap of the errors e = measured - fit (centred), replicates fit + e*
    errors = -(residuals - residuals.mean())
    rng = np.random.default_rng(seed)
    dt = float(np.median(np.diff(recording.time)))
    block = int(min(max(1, round(BLOCK_SECONDS / dt)), n))
    count = -(-n // block)
    draws = [np.concatenate([errors[k:k + block]
                             for k in rng.integers(0, n - block + 1, size=count)])[:n]
             for _ in range(int(replicates))]
    if refit:
        replicate_x = []
        for e in draws:
            problem = _Projected(model.with_data(theta + e), float(model.setting(x)[2]))
            problem.best = (math.inf, problem.onset)
            replicate_x.append(problem.solve(problem.sub(x), problem.sub(low), problem.sub(high),
                                             REFIT_NFEV)[0])
            model.solves = problem.model.solves
    else:
        # one Gauss-Newton step from the fit, linearised there: min |J dx - e*| (J^T r = 0 at
        # the fit); J^+ from the SVD of the column-scaled Jacobian
        keep = s > s[0] * 1e-12
        pinv = (vt[keep].T / s[keep]) @ u[:, keep].T / scale[:, None]
        replicate_x = [x + pinv @ e for e in draws]
    replicate_x = np.array(replicate_x).reshape(-1, p)
    replicate_values = np.array([model.external(row) for row in replicate_x])
    values = model.external(x)
    std = (replicate_values.std(axis=0, ddof=1) if len(replicate_values) > 1
           else np.full(p, math.nan))
    flagged = set()
    for k in np.flatnonzero(s < SINGULAR_RATIO * s[0]):
        direction = vt[k] / scale
        direction = direction / np.abs(direction).max()
        involved = [j for j in range(p) if abs(direction[j]) > 0.2]
        terms = ", ".join(f"{'log ' if model.coordinates[j] == 'log' else ''}{names[j]} "
                          f"{direction[j]:+.2f}" for j in involved)
        notes.append(f"not identifiable from this movement: {', '.join(names[j] for j in involved)}"
                     f" (the direction {terms} changes the planned angle by {s[k] / s[0]:.1e} of "
                     f"the best-determined one); the values are where the fit stopped")
        flagged.update(involved)
        std[involved] = math.inf  # unbounded along that direction
    for j, name in enumerate(names):
        if j not in flagged and model.coordinates[j] == "log" and \
                not std[j] <= RELATIVE_STD_LIMIT * values[j]:
            notes.append(f"not determined by this movement: {name} (std {std[j]:.3g} exceeds "
                         f"{RELATIVE_STD_LIMIT:.0%} of its value)")
    curve = model.curve(x)
    return CsvIdentification(
        names=names, values=values, std=std, start=model.external(x0), rms=rms, samples=n,
        solves=model.solves, replicates=len(replicate_values), block=block,
        program=curve.program, fitted_theta=theta, nominal=nominal, notes=tuple(notes),
        ignored=recording.ignored, refit=refit, singular_ratio=ratio,
        replicate_values=replicate_values, profile=profile)


def planned_recording(request, params=ModelParameters(), onset=0.2, rate=200.0, after=0.3,
                      noise=0.0, seed=0, intervals=100):
    """A synthetic :class:`AngleRecording` of the model's optimal movement for ``request``
    (planned on ``intervals``, the service's default grid): rest at P0 from t = 0, the program
    from ``onset``, rest at Pf for ``after`` seconds, sampled at ``rate`` Hz, plus Gaussian
    noise of std ``noise`` [rad]. For validation: the fit knows none of it."""
    program = plan(request, params, intervals=intervals)
    if not program.success:
        raise InvalidInputError(f"the synthetic movement could not be planned: {program.message}")
    end = onset + request.duration + after
    t = np.arange(int(math.floor(end * rate)) + 1) / rate
    tau = t - onset
    theta = np.where(tau <= 0.0, request.p0, request.pf)
    inside = (tau > 0.0) & (tau < request.duration)
    theta[inside] = sample_states(program.commands(), states_of(program), tau[inside], params)[0]
    theta = theta + noise * np.random.default_rng(seed).standard_normal(len(t))
    return AngleRecording(t, theta, "synthetic", "angle")


def write_csv(recording, path, degrees=True, extra=None):
    """Write ``recording`` as CSV (``time``, ``angle_deg`` or ``angle``, then ``extra``:
    {column: values}, e.g. EMG)."""
    extra = dict(extra or {})
    column = "angle_deg" if degrees else "angle"
    angle = np.degrees(recording.theta) if degrees else recording.theta
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["time", column, *extra])
        for k, (t, value) in enumerate(zip(recording.time, angle)):
            writer.writerow([f"{t:.6f}", f"{value:.6f}", *(f"{v[k]:.6g}" for v in extra.values())])
    return Path(path)
