"""What the higher centre asks for: a movement request (P0, Pf, P_h, t_f, boundary choice, an
optional measured start state) and its validation against the model's ranges."""

from dataclasses import dataclass
import math

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.model import dynamics as model

MAX_DURATION = 10.0  # s; far slower than any movement the model is meant for

#: The boundary co-activations a request may choose by name (see :class:`MovementRequest`).
COACTIVATION_ENDS = ("rest", "free_equal")

#: Named pairs (c(0), c(t_f)) of boundary co-activations: rest postures at these co-activations
#: (the evidence for each is in docs/reproduction.md, *Start and end apart*). "relaxed_start":
#: no co-activation at the start (a = 0, sigma = 0) and c = 0.15 at the end, the best pair of
#: the study on the literal eqs. (16)-(17) and Fig. 2's shape (no quiet start, an overshoot
#: within Fig. 2A, the best-scaling P_h near 0.3), but not of the paper's claims overall.
COACTIVATION_PRESETS = {"relaxed_start": (0.0, 0.15)}


@dataclass(frozen=True)
class MovementRequest:
    """What the higher centre asks for (SI units).

    Attributes:
        p0: initial joint angle P0 [rad] (0 = full extension, flexion positive).
        pf: final joint angle Pf [rad].
        p_h: pulse height, the upper bound of N(t) in (11) [-], 0 < p_h <= 1.
        duration: movement window t_f [s], > 0; None: chosen by velocity scaling
            (only through :func:`elbow_motor_program.core.planning.service.plan`).
        coactivation_ends: the co-activation of the start and end postures: "rest" (c = c_rest
            at both ends), "free_equal" (c(0) = c(t_f), chosen by the optimisation within
            [0, P_h]), a preset name of :data:`COACTIVATION_PRESETS`, or a pair (c(0), c(t_f))
            [-] in [0, 1], c(0) None for a start co-activation the optimisation chooses within
            [0, P_h]. Each end is a rest posture (:func:`rest_posture`) at its co-activation.
        initial_state: None (rest at P0, the boundary conditions (15)) or a full measured
            state (theta, theta_dot, beta, a_f, a_e, c) in SI units to plan from; its theta
            must equal ``p0`` (:meth:`from_state` builds such a request).
        final_window: None (the movement ends at rest at ``pf``) or (low, high) [rad]: the
            final rest posture is free within this part of the joint range, the optimisation
            chooses it (a planned stop: :meth:`stop`); ``pf`` must lie in it.
        excursion_window: None, or (low, high) [rad]: a soft window on theta(t) over the whole
            movement, left only by as little as the limb must (a stop's overshoot limit, a
            second start's window; its slack is weighed by ``ocp.STOP_EXCURSION_WEIGHT``).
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
        """The OCP variant: "stop" (a soft excursion window), "free_equal" (a boundary
        co-activation the optimisation chooses: "free_equal", or a pair (None, c_f)) or "rest"
        (fixed ends, whatever their co-activation: only the bounds differ)."""
        ends = self.coactivation_ends
        if self.excursion_window is not None:
            return "stop"
        if ends == "free_equal" or (not isinstance(ends, str) and ends[0] is None):
            return "free_equal"
        return "rest"

    def start_state(self, params):
        """The state x(0) the movement starts from: the initial state, or the rest posture at
        P0 (:func:`rest_posture`) at the start co-activation of ``coactivation_ends`` (c_rest
        where the optimisation chooses it)."""
        if self.initial_state is not None:
            return np.array(self.initial_state, dtype=float)
        start, _ = self.end_coactivations(params)
        return rest_posture(self.p0, params.c_rest if start is None else start, params)

    def end_state(self, params):
        """The state x(t_f) the movement ends in: the rest posture at Pf at the end
        co-activation (c_rest where the optimisation chooses it)."""
        _, end = self.end_coactivations(params)
        return rest_posture(self.pf, params.c_rest if end is None else end, params)

    def end_coactivations(self, params):
        """(c(0), c(t_f)) of ``coactivation_ends`` [-]; None where the optimisation chooses it
        ("free_equal": both, equal; a pair (None, c_f): the start)."""
        ends = self.coactivation_ends
        if isinstance(ends, str):
            if ends == "rest":
                return params.c_rest, params.c_rest
            if ends == "free_equal":
                return None, None
            return COACTIVATION_PRESETS[ends]
        return tuple(None if c is None else float(c) for c in ends)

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
        ends = check_coactivation_ends(self.coactivation_ends, self.p_h)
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
            if ends == "free_equal" or (not isinstance(ends, str) and ends[0] is None):
                raise InvalidInputError(
                    f"excursion_window needs fixed end co-activations: coactivation_ends = "
                    f"{self.coactivation_ends!r} lets the optimisation choose one")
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
            coactivation_ends=ends,
            initial_state=initial_state,
        )


def check_coactivation_ends(ends, p_h=1.0):
    """``ends`` (see :class:`MovementRequest`) validated: a name, or a pair as a tuple of floats
    (c(0) may be None); raises InvalidInputError naming the value and the allowed range."""
    names = (*COACTIVATION_ENDS, *COACTIVATION_PRESETS)
    name = ends if isinstance(ends, str) else None
    if name is not None:
        if name not in names:
            raise InvalidInputError(
                f"coactivation_ends = {name!r} is not one of {', '.join(map(repr, names))} "
                "nor a pair (c(0), c(t_f))")
        if name in COACTIVATION_ENDS:
            return name
        ends = COACTIVATION_PRESETS[name]
    try:
        start, end = ends
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"coactivation_ends = {ends!r} is neither one of {', '.join(map(repr, names))} nor "
            "a pair (c(0), c(t_f))") from None
    if start is not None:
        start = check_range("coactivation_ends c(0)", start, 0.0, 1.0)
    end = check_range("coactivation_ends c(t_f)", end, 0.0, 1.0)
    reachable = max(p_h, 0.0 if start is None else start)
    if end > reachable:
        raise InvalidInputError(
            f"coactivation_ends {name or ''} c(t_f) = {end:g} cannot be reached: c follows "
            f"N <= P_h = {p_h:g} (eq. (7)) from c(0) = "
            f"{'at most P_h' if start is None else f'{start:g}'}; it needs P_h >= {end:g}"
            .replace("  ", " "))
    return name or (start, end)


def rest_posture(theta, c, params):
    """The rest posture at ``theta`` [rad] and co-activation ``c`` [-]: the steady state of
    eqs. (3)-(8) with N = c held, theta_dot = 0 and T = 0, beta - theta =
    :func:`model.rest_offset` (0 for the paper's symmetric muscles with b_f = b_e, where this is
    :func:`model.rest_state` at c = c_rest) and a_i = u_i. With c = 0 (no co-activation) beta =
    theta, a = 0: nothing holds the joint, a rest only while b_f = b_e."""
    offset = model.rest_offset(params, c) if c > 0 else 0.0
    u_f, u_e = model.muscle_inputs(theta, theta + offset, c, params)
    return np.array([theta, 0.0, theta + offset, u_f, u_e, c], dtype=float)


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
