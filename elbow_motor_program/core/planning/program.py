"""A planned movement (:class:`MotorProgram`): descending commands, predicted movement, cost and
diagnostics, the verdict on it and the sentences that describe its active bounds."""

from dataclasses import asdict, dataclass, field
import math

import numpy as np

from elbow_motor_program.core.planning.options import SOLVER_NAMES, SolverReport
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.planning.verification import Verification
from elbow_motor_program.core.model.parameters import ModelParameters

@dataclass
class MotorProgram:
    """A planned movement: descending commands, predicted movement, cost and diagnostics.

    All arrays share the time grid ``t`` (K = intervals + 1 samples). ``beta`` is linear between
    samples; ``N[k]`` holds on [t_k, t_k+1) and its last sample repeats the last interval's value.
    """

    request: MovementRequest
    parameters: ModelParameters
    t: np.ndarray
    beta: np.ndarray
    N: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    a_f: np.ndarray
    a_e: np.ndarray
    c: np.ndarray
    u_f: np.ndarray
    u_e: np.ndarray
    K_f: np.ndarray
    K_e: np.ndarray
    sigma: np.ndarray
    torque: np.ndarray
    cost: float
    solver: SolverReport
    verification: Verification
    success: bool
    message: str
    decision: np.ndarray = field(repr=False, default=None)
    multipliers: tuple = field(repr=False, default=None)

    SIGNALS = ("t", "beta", "N", "theta", "theta_dot", "u_f", "u_e", "K_f", "K_e", "sigma",
               "torque", "c", "a_f", "a_e")
    #: Rows of :meth:`prediction`: the predicted movement and muscle signals (SI units).
    PREDICTION_NAMES = ("theta", "theta_dot", "u_f", "u_e", "K_f", "K_e", "sigma", "torque", "c",
                        "a_f", "a_e")

    @property
    def intervals(self):
        return len(self.t) - 1

    @property
    def beta_dot(self):
        """beta_dot on each interval [rad/s] (length K - 1)."""
        return np.diff(self.beta) / np.diff(self.t)

    def commands(self):
        """3 x K array: rows t [s], beta [rad], N [-]."""
        return np.vstack([self.t, self.beta, self.N])

    def prediction(self):
        """len(PREDICTION_NAMES) x K array of the predicted signals, rows in that order."""
        return np.vstack([getattr(self, name) for name in self.PREDICTION_NAMES])

    def to_dict(self):
        """JSON-ready dictionary in SI units (arrays as lists); non-finite numbers (the NaN of
        a verification that did not run, a diverged iterate) become None, i.e. JSON null, so
        strict parsers accept the file."""
        def finite(value):
            if isinstance(value, dict):
                return {key: finite(item) for key, item in value.items()}
            if isinstance(value, (list, tuple)):
                return [finite(item) for item in value]
            if isinstance(value, float) and not math.isfinite(value):
                return None
            return value

        data = {name: np.asarray(getattr(self, name), dtype=float).tolist() for name in self.SIGNALS}
        data.update({
            "cost": float(self.cost),
            "success": bool(self.success),
            "message": self.message,
            "inputs": {key: value for key, value in asdict(self.request).items()
                       if value is not None or key not in ("initial_state", "final_window",
                                                           "excursion_window")},
            "parameters": self.parameters.as_dict(),
            "solver": {key: value for key, value in asdict(self.solver).items()},
            "verification": {
                "final_error_deg": float(self.verification.final_error_deg),
                "max_deviation_deg": float(self.verification.max_deviation_deg),
                "method": self.verification.method,
            },
        })
        return finite(data)


_REACH_TOLERANCE_DEG = 0.5


def judge(program):
    """(success, sentence) of a program: converged, and its re-simulation within 0.5 deg."""
    request, report = program.request, program.solver
    movement = (f"{math.degrees(request.p0):.1f} deg -> {math.degrees(request.pf):.1f} deg in "
                f"{request.duration:.3f} s with P_h = {request.p_h:.2f}")
    if not report.converged:
        hint = {
            "Infeasible_Problem_Detected": "the movement is probably too fast for this pulse "
                                           "height: allow a longer duration or a larger P_h",
            "Maximum_Iterations_Exceeded": "raise the iteration limit, or allow a longer "
                                           "duration or a larger P_h",
            "Maximum_WallTime_Exceeded": "raise the wall-time limit or use fewer intervals",
            "Negative_Cost": "the result exploits the transcription (negative sigma inside a "
                             "step): use the IPOPT solver or more intervals",
        }.get(report.status, "try a longer duration, a larger P_h or more intervals")
        return False, (f"No motor program for {movement}: {SOLVER_NAMES[report.solver]} ended with "
                       f"{report.status}; {hint}.")
    verification = program.verification
    if max(verification.final_error_deg, verification.max_deviation_deg) > _REACH_TOLERANCE_DEG:
        return False, (f"The program for {movement} converged, but the independent re-simulation "
                       f"ends {verification.final_error_deg:.2f} deg from Pf and deviates up to "
                       f"{verification.max_deviation_deg:.2f} deg from the plan (allowed "
                       f"{_REACH_TOLERANCE_DEG} deg): use more intervals.")
    return True, (f"Planned {movement}: J = {program.cost:.4g}, {report.iterations} "
                  f"{SOLVER_NAMES[report.solver]} "
                  f"iterations in {1000 * report.wall_s:.0f} ms.")


_ACTIVE_TOLERANCE = 1e-4


def describe_active_bounds(program):
    """Which bounds are active and where, as sentences (time windows in ms)."""
    p, t = program.parameters, program.t
    offset = program.beta - program.theta
    checks = [
        (program.N[:-1] >= program.request.p_h - _ACTIVE_TOLERANCE,
         f"N(t) at its upper bound P_h = {program.request.p_h:g} (11)"),
        (program.N[:-1] <= _ACTIVE_TOLERANCE, "N(t) at its lower bound 0 (11)"),
        (offset >= p.beta_offset_max - _ACTIVE_TOLERANCE,
         f"beta leads theta by the maximum 1/(2 r_e) = {p.beta_offset_max:.3g} rad (10): "
         "extensor input u_e at zero"),
        (offset <= p.beta_offset_min + _ACTIVE_TOLERANCE,
         f"beta lags theta by the maximum 1/(2 r_f) = {-p.beta_offset_min:.3g} rad (10): "
         "flexor input u_f at zero"),
        (_interior(program.theta <= p.theta_min + _ACTIVE_TOLERANCE),
         "theta at its lower joint limit (9)"),
        (_interior(program.theta >= p.theta_max - _ACTIVE_TOLERANCE),
         "theta at its upper joint limit (9)"),
    ]
    sentences = []
    for mask, what in checks:
        windows = active_windows(mask, t)
        if windows:
            spans = ", ".join(f"{1000 * a:.0f}-{1000 * b:.0f} ms" if b > a else f"{1000 * a:.0f} ms"
                              for a, b in windows)
            sentences.append(f"{what} during {spans}")
    return sentences


def _interior(mask):
    """The mask without its first and last node (the fixed boundary postures)."""
    mask = mask.copy()
    mask[[0, -1]] = False
    return mask


def active_windows(mask, t):
    """Maximal runs of True in ``mask`` as (start, end) times. ``mask`` has one entry per node
    (len(t)) or per interval (len(t) - 1); an interval run i..j spans [t_i, t_j+1]."""
    per_interval = len(mask) == len(t) - 1
    windows, start = [], None
    for index, flag in enumerate(np.append(mask, False)):
        if flag and start is None:
            start = index
        elif not flag and start is not None:
            windows.append((t[start], t[index] if per_interval else t[index - 1]))
            start = None
    return windows
