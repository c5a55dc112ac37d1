"""What the higher centre asks for: a movement request (P0, Pf, P_h, t_f, boundary choice, an
optional measured start state) and its validation against the model's ranges."""

from dataclasses import dataclass
import math

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.model import dynamics as model

MAX_DURATION = 10.0  # s; far slower than any movement the model is meant for

#: The boundary co-activations a request may choose (see the module docstring).
COACTIVATION_ENDS = ("rest", "free_equal")


@dataclass(frozen=True)
class MovementRequest:
    """What the higher centre asks for (SI units).

    Attributes:
        p0: initial joint angle P0 [rad] (0 = full extension, flexion positive).
        pf: final joint angle Pf [rad].
        p_h: pulse height, the upper bound of N(t) in (11) [-], 0 < p_h <= 1.
        duration: movement window t_f [s], > 0; None: chosen by velocity scaling
            (only through :func:`elbow_motor_program.core.planning.service.plan`).
        coactivation_ends: the co-activation of the start and end postures, one of
            :data:`COACTIVATION_ENDS`: "rest" (c = c_rest at both ends) or "free_equal"
            (c(0) = c(t_f), chosen by the optimisation within [0, P_h]).
        initial_state: None (rest at P0, the boundary conditions (15)) or a full measured
            state (theta, theta_dot, beta, a_f, a_e, c) in SI units to plan from; its theta
            must equal ``p0`` (:meth:`from_state` builds such a request).
        final_window: None (the movement ends at rest at ``pf``) or (low, high) [rad]: the
            final rest posture is free within this part of the joint range, the optimisation
            chooses it (a planned stop: :meth:`stop`); ``pf`` must lie in it.
        excursion_window: None, or (low, high) [rad]: a soft window on theta(t) over the whole
            movement, left only by as little as the limb must (a stop's overshoot limit; its
            slack is weighed by ``ocp.STOP_EXCURSION_WEIGHT``). Only with ``final_window``.
    """

    p0: float
    pf: float
    p_h: float = 1.0
    duration: float = 0.25
    coactivation_ends: str = "rest"
    initial_state: tuple = None
    final_window: tuple = None
    excursion_window: tuple = None

    @classmethod
    def from_state(cls, state, pf, p_h=1.0, duration=0.25):
        """A request from the measured ``state`` (theta, theta_dot, beta, a_f, a_e, c)."""
        state = tuple(float(v) for v in np.ravel(state))
        return cls(state[0] if state else math.nan, pf, p_h, duration, initial_state=state)

    @classmethod
    def stop(cls, state, duration, final_window, excursion_window=None, p_h=1.0):
        """A planned stop: from ``state`` to rest anywhere in ``final_window`` = (low, high)
        [rad] within ``duration`` [s], minimal effort, theta(t) kept in the soft
        ``excursion_window`` (pf, the window's reference, is the state's theta clipped to it)."""
        state = tuple(float(v) for v in np.ravel(state))
        low, high = (float(v) for v in final_window)
        pf = min(max(state[0], low), high) if state else math.nan
        return cls(state[0] if state else math.nan, pf, p_h, duration, initial_state=state,
                   final_window=(low, high),
                   excursion_window=None if excursion_window is None
                   else tuple(float(v) for v in excursion_window))

    @property
    def variant(self):
        """The OCP variant: "stop" (a soft excursion window), "free_equal" or "rest"."""
        return "stop" if self.excursion_window is not None else self.coactivation_ends

    def start_state(self, params):
        """The state x(0) the movement starts from: the initial state, or rest at P0."""
        if self.initial_state is None:
            return model.rest_state(self.p0, params)
        return np.array(self.initial_state, dtype=float)

    def validated(self, params, auto_duration=False):
        """The request with every field checked against ``params``; raises InvalidInputError.
        With ``auto_duration`` a duration of None (chosen by velocity scaling) is accepted."""
        low, high = params.theta_min, params.theta_max
        duration = self.duration
        if duration is not None or not auto_duration:
            if duration is None:
                raise InvalidInputError(
                    "duration = None (chosen by velocity scaling) is planned by "
                    "elbow_motor_program.core.planning.service.plan, not by the planner itself")
            duration = check_range("duration", duration, 0.0, MAX_DURATION, unit="s",
                                   low_open=True)
        if self.coactivation_ends not in COACTIVATION_ENDS:
            raise InvalidInputError(
                f"coactivation_ends = {self.coactivation_ends!r} is not one of "
                f"{', '.join(repr(c) for c in COACTIVATION_ENDS)}")
        initial_state = None
        if self.initial_state is not None:
            initial_state = check_initial_state(self.initial_state, params)
            if not math.isclose(float(self.p0), initial_state[0], rel_tol=0.0, abs_tol=1e-9):
                raise InvalidInputError(
                    f"p0 = {float(self.p0):.6g} rad differs from the initial state's theta = "
                    f"{initial_state[0]:.6g} rad; they must agree (or give no initial state)")
        if initial_state is not None and self.coactivation_ends != "rest":
            raise InvalidInputError(
                f"coactivation_ends = {self.coactivation_ends!r} chooses the start posture; a "
                "request from a measured initial state starts from that state: give one or the other")
        window = None
        if self.final_window is not None:
            window = tuple(_check_angle(f"final_window {side}", value, low, high) for side, value
                           in zip(("low", "high"), self.final_window))
            if not window[0] <= self.pf <= window[1]:
                raise InvalidInputError(
                    f"final_window [{window[0]:.4g}, {window[1]:.4g}] rad must hold pf = "
                    f"{float(self.pf):.4g} rad")
        excursion = self.excursion_window
        if excursion is not None:
            if window is None:
                raise InvalidInputError("excursion_window is a stop's: it needs a final_window")
            excursion = tuple(check_range(f"excursion_window {side}", value, -math.inf, math.inf,
                                          unit="rad")
                              for side, value in zip(("low", "high"), excursion))
            if excursion[0] > excursion[1]:
                raise InvalidInputError(f"excursion_window [{excursion[0]:.4g}, "
                                        f"{excursion[1]:.4g}] rad is empty")
        return MovementRequest(
            final_window=window, excursion_window=excursion,
            p0=_check_angle("p0", self.p0, low, high),
            pf=_check_angle("pf", self.pf, low, high),
            p_h=check_range("p_h", self.p_h, 0.0, 1.0, low_open=True),
            duration=duration,
            coactivation_ends=self.coactivation_ends,
            initial_state=initial_state,
        )


def check_initial_state(state, params):
    """The initial state (theta, theta_dot, beta, a_f, a_e, c) as a tuple of floats; raises
    InvalidInputError, naming the value and the allowed range, unless it has six finite values,
    theta lies in the joint range (9), beta - theta within (10), a_f, a_e and c in [0, 1]."""
    try:
        values = [float(v) for v in np.ravel(np.asarray(state, dtype=float))]
    except (TypeError, ValueError):
        raise InvalidInputError(f"initial_state = {state!r} is not a list of numbers") from None
    if len(values) != len(model.STATE_NAMES):
        raise InvalidInputError(
            f"initial_state has {len(values)} values; 6 are required "
            f"({', '.join(model.STATE_NAMES)}), or none for rest at p0")
    for name, value in zip(model.STATE_NAMES, values):
        if not math.isfinite(value):
            raise InvalidInputError(f"initial_state {name} = {value} is not a finite number")
    theta, _, beta, *activations = values
    _check_angle("initial_state theta", theta, params.theta_min, params.theta_max)
    low, high = model.offset_bounds(params)
    offset = beta - theta
    if not low <= offset <= high:
        raise InvalidInputError(
            f"initial_state beta - theta = {offset:.4g} rad ({math.degrees(offset):.2f} deg) "
            f"violates constraint (10): it must lie in [{low:.4g}, {high:.4g}] rad "
            "(both muscle inputs non-negative)")
    for name, value in zip(model.STATE_NAMES[3:], activations):
        check_range(f"initial_state {name}", value, 0.0, 1.0)
    return tuple(values)


def _check_angle(name, value, low, high):
    angle = check_range(name, value, -math.inf, math.inf, unit="rad")
    if not low <= angle <= high:
        raise InvalidInputError(
            f"{name} = {angle:.4g} rad ({math.degrees(angle):.1f} deg) is outside the joint range "
            f"[{low:.4g}, {high:.4g}] rad ([{math.degrees(low):.0f}, {math.degrees(high):.0f}] deg) "
            "of constraint (9)")
    return angle
