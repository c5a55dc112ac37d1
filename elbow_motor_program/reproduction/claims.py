"""The paper's claims of Sects. 4.1-4.4 and 5, each checked against the computed results.

Grading follows the paper's words (issue 20). Where the paper measures with eqs. (16)-(17), the
verdict uses them literally (from t = 0, no time shift); the project's time-shifted measure is
reported beside it as an extension (:attr:`Claim.extension`), never in its place. Direction
words are defined on the figure's axes (:data:`COUNTERCLOCKWISE`). A statement about a family
of velocity-scaled movements (Figs. 6, 7) is graded only if that family is well scaled by
:data:`WELL_SCALED` (else "not counted", with the numbers). Compound sentences are split into
one claim per statement.

Every verdict threshold is a named constant next to the paper sentence it tests. A claim is
identified by its figure and its paper sentence (:attr:`Claim.key`), which is how the report and
the tests match verdicts.
"""

from dataclasses import dataclass, replace
import math

import numpy as np

from elbow_motor_program.core.planning import scaling
from elbow_motor_program.core.planning.scaling import REFERENCE, scaling_error
from elbow_motor_program.reproduction import analysis

CONFIRMED, PARTLY, NOT_CONFIRMED = "confirmed", "partly confirmed", "not confirmed"
#: A statement about well-scaled movements, on a family that is not well scaled.
NOT_COUNTED = "not counted"
VERDICTS = (CONFIRMED, PARTLY, NOT_CONFIRMED, NOT_COUNTED)


@dataclass(frozen=True)
class Claim:
    """One statement of the paper and what our results say about it.

    ``ours`` and ``verdict``: the paper's own measure; ``extension`` and
    ``extension_verdict``: the project's time-shifted measure of the same statement ("" where
    the statement does not use eqs. (16)-(17)).
    """

    figure: str
    paper: str
    ours: str
    verdict: str
    why: str = ""
    extension: str = ""
    extension_verdict: str = ""

    @property
    def key(self):
        """(figure, paper sentence): how the report and the tests identify the claim."""
        return self.figure, self.paper

    @property
    def counted(self):
        return self.verdict != NOT_COUNTED


#: The pulse heights of Fig. 4 drawn in Fig. 5A (the paper shows four).
FIG5_SHOWN = (1.0, 0.6, 0.3, 0.2)

# --- verdict thresholds, each with the sentence it tests ------------------------------------------

#: "It is clear that the deceleration phase of all velocities line up very well with each other.
#: The difference occurs mainly in the acceleration phase" (Sect. 4.3): the spread of the
#: acceleration-phase errors must exceed the deceleration-phase spread by this factor, and each
#: drawn movement's acceleration error must exceed its deceleration error.
PHASE_SPREAD_RATIO = 2.0

#: "As the pulse height decreases, the rising edge of velocity rotates counterclockwise about
#: that of the reference velocity" (Sect. 4.3). On Fig. 5's axes (normalised time t' to the
#: right, normalised velocity V' up) a rising edge turned counterclockwise gets steeper: its
#: slope over the reference's must rise as P_h falls (sign -1 against P_h; partly: rank
#: correlation at least TREND_STRONG), and straddle 1, so that the edges turn about the
#: reference's.
COUNTERCLOCKWISE = -1
TREND_STRONG = 0.8

#: "For movements of a larger distance, the movement duration is generally increased" (Sect.
#: 4.4): each step up in distance must lengthen the tuned duration by more than the search's
#: tolerance in t_f [s].
DURATION_STEP = 0.01

#: "all movements ... have the same rate of initial acceleration" (Sect. 4.4): largest over
#: smallest initial acceleration (:func:`analysis.initial_acceleration`) at most this.
SAME_RATE = 1.2

#: "The joint stiffness and magnitude of muscle activation are slightly different to make a
#: movement of greater distance" (Sect. 4.4): the relative spread (max - min) / min of the peak
#: stiffness and of the peak agonist input both at most this (and not zero: "different").
SLIGHT = 0.25

#: "there is a small overshoot of the EP with respect to the final position" (Sect. 5): Fig. 2A's
#: axis ends at 2.2 rad = 126 deg, 10 deg beyond Pf = 116 deg, so the paper's overshoot of its
#: 36 deg movement is at most 10/36 = 0.28 of the distance; beyond it the curve leaves the
#: paper's panel (not confirmed).
SMALL_OVERSHOOT = 0.28

#: "This asymmetry arises from the presence of joint viscosity" (Sect. 5) and "The imbalance in
#: acceleration and deceleration efforts arises from the presence of joint viscosity" (Sect.
#: 4.1): with B = 0 the velocity asymmetry (deceleration - acceleration) / (deceleration +
#: acceleration), resp. the torque imbalance (accelerating / braking torque - 1), must fall to
#: at most this fraction of its value with B = 0.03 sigma in every movement tried (partly: fall
#: in every one).
ASYMMETRY_LEFT = 0.5

#: "when a large variation in the equilibrium trajectory occurs ... the joint stiffness is low"
#: (Sect. 5): Spearman's correlation of |beta_dot| and sigma at most this (partly: below 0).
STIFFNESS_CORRELATION = -0.3

#: "The scaled velocity profiles superimpose well with the reference velocity" (Sects. 4.3,
#: 4.4): a scaling error E below this [-] (the reference's own 100 vs 200 interval grids differ
#: by about 0.005; the untuned Fig. 6 movements at P_h = 1 reach 0.05).
WELL_SCALED = 0.03

#: Neighbouring local optima of the NLP (J within 0.2 %) move E by up to this [-] (see the
#: report's *Local optima*): two errors closer than it are the same.
LOCAL_OPTIMA_E = 0.002

#: "the pulse height of that movement should be in the neighborhood of 0.3" (Sect. 4.3).
BEST_PH, BEST_PH_TOLERANCE = 0.3, 0.05

#: How the report names the two measures of eqs. (16)-(17).
LITERAL_NAME = "literal eqs. (16)-(17)"
SHIFTED_NAME = "time-shifted (ours)"


def _degrees(value):
    return f"{math.degrees(value):.1f}°"


def _list(values, form="{:.3g}"):
    return ", ".join(form.format(v) for v in values)


def _direction(values):
    """+1 if ``values`` never decrease, -1 if they never increase, else 0."""
    steps = np.diff(values)
    return 1 if np.all(steps >= 0) else -1 if np.all(steps <= 0) else 0


def _rank_correlation(x, y):
    """Spearman's rank correlation of two sequences."""
    ranks = [np.argsort(np.argsort(v)) for v in (x, y)]
    return float(np.corrcoef(*ranks)[0, 1])


def _trend(x, y, sign, name, why="", strong=TREND_STRONG):
    """(verdict, why) on "y grows with x" (sign +1) or "y falls as x grows" (sign -1): monotone
    -> confirmed, else partly if Spearman's rank correlation is at least ``strong`` in the
    expected direction, else not; ``why`` then also names the steps against the trend."""
    order = np.argsort(x)
    xs, ys = np.asarray(x, dtype=float)[order], np.asarray(y, dtype=float)[order]
    if _direction(ys) == sign:
        return CONFIRMED, why
    rho = _rank_correlation(x, y)
    against = [f"{xs[i]:g} -> {xs[i + 1]:g}: {ys[i]:.3g} -> {ys[i + 1]:.3g}"
               for i in range(len(xs) - 1) if sign * (ys[i + 1] - ys[i]) < 0]
    kind = "Not monotone" if sign * rho > 0 else "The opposite trend"
    reason = (f"{kind}: against the trend for {name} = {'; '.join(against)} (rank "
              f"correlation {rho:+.2f}).")
    return (PARTLY if sign * rho >= strong else NOT_CONFIRMED), f"{why} {reason}".strip()


def _rest_limits(r):
    """The Fig. 2 feasibility limit for each c_rest of the boundary study, as a sentence."""
    limits = sorted((x.variant.c_rest, x.limit) for x in r.study
                    if x.variant.ends == "rest" and x.variant.reference == 0.22)
    if len(limits) < 2:
        return ""
    too_slow = [c for c, limit in limits if limit > REFERENCE.duration]
    return ("The feasibility limit of the Fig. 2 movement depends on the resting co-activation "
            f"c_rest, which the paper does not state: {_list([limit for _, limit in limits], '{:.3f}')} "
            f"s for c_rest = {_list([c for c, _ in limits], '{:g}')}"
            + (f"; the paper's 0.22 s is infeasible for c_rest = {_list(too_slow, '{:g}')}."
               if too_slow else "."))


def _ri_invariance(r, tolerance_deg=1.0):
    """A sentence: for which RI gains of Fig. 3 theta(t) stays within ``tolerance_deg`` of its
    course at r = 1, and why the invariance weakens where it does not."""
    sweep = r.ri_sweep
    gains = [p.parameters.r_f for p in sweep]
    base = sweep[gains.index(1.0)] if 1.0 in gains else r.reference
    others = [(g, math.degrees(np.max(np.abs(p.theta - base.theta))))
              for g, p in zip(gains, sweep) if p is not base]
    inside = [g for g, change in others if change < tolerance_deg]
    outside = [g for g, change in others if change >= tolerance_deg]
    text = (f"theta(t) stays within {tolerance_deg:g}° of its course at r = 1 for r = "
            f"{_list(inside, '{:g}') or 'none of the gains'}")
    if outside:
        text += f" and departs by more at r = {_list(outside, '{:g}')}"
    return ("The invariance is approximate: " + text + "; it weakens as r grows, because "
            "sigma theta_dot^2 in J does not scale with r.")


def _pair_check(r):
    small, large = r.scaling_pair
    return (f"Checked: {math.degrees(scaling.amplitude(small)):.0f}° and "
            f"{math.degrees(scaling.amplitude(large)):.0f}° planned independently at P_h = "
            f"{small.request.p_h:g} in {small.request.duration:g} s have N(t) equal to "
            f"{np.max(np.abs(small.N - large.N)):.0e} and a J ratio of "
            f"{large.cost / small.cost:.4f}.")


def _window_text(sentence):
    return sentence.split(" during ")[-1]


_SYMMETRY = ("With the symmetric muscles of Table 1 and our defaults (b_f = b_e, r_f = r_e), the "
             "stiffness sigma depends on N(t) only and, for a given N(t), theta and beta are linear "
             "in the amplitude and J quadratic: unless constraint (10) is active, the optimal "
             "program for k times the distance is k times the program, with the same N(t), sigma(t) "
             "and normalised velocity, and J multiplied by k^2.")


def claims(results):
    """Every claim of Sects. 4.1-4.4 (Figs. 2-7) checked against ``results``."""
    return (_fig2_claims(results) + _discussion_claims(results) + _fig3_claims(results)
            + _fig4_claims(results) + _fig5_claims(results) + _fig6_claims(results)
            + _fig7_claims(results))


def counts(found):
    """{verdict: number of claims} over :data:`VERDICTS`."""
    return {v: sum(c.verdict == v for c in found) for v in VERDICTS}


#: Shortest durations [s] of the Fig. 2 movement that confirm "about 0.2 s", or partly do.
FASTEST_CONFIRMED = (0.18, 0.25)
FASTEST_PARTLY = (0.15, 0.30)


def _range_text(bounds):
    return f"{bounds[0]:g} s <= shortest <= {bounds[1]:g} s"


def fastest_movement_verdict(shortest):
    """The verdict on "the fastest 36 deg movement at P_h = 1 takes about 0.2 s" for the measured
    shortest feasible duration ``shortest`` [s]: confirmed within :data:`FASTEST_CONFIRMED`,
    partly confirmed within :data:`FASTEST_PARTLY`, else not confirmed."""
    low, high = FASTEST_CONFIRMED
    if low <= shortest <= high:
        return CONFIRMED
    low, high = FASTEST_PARTLY
    return PARTLY if low <= shortest <= high else NOT_CONFIRMED


#: beta - theta counts as leading (lagging) beyond this fraction of its largest |beta - theta|.
N_SHAPE_LEVEL = 0.1


def n_shape(program):
    """(leads, lags, in order): beta - theta positive somewhere, negative somewhere, and the
    lead first ("the equilibrium trajectory leads the movement trajectory initially ... but
    then lags behind it", Sect. 4.1): beta - theta exceeds N_SHAPE_LEVEL of its largest
    magnitude above theta before it does below. Measured from the start posture's offset (0 for
    the paper's symmetric muscles; with unequal muscles the rest posture holds beta off theta),
    in the movement's direction."""
    direction = math.copysign(1.0, program.request.pf - program.request.p0)
    offset = direction * (program.beta - program.theta)
    offset = offset - offset[0]
    level = N_SHAPE_LEVEL * np.max(np.abs(offset))
    above, below = np.flatnonzero(offset > level), np.flatnonzero(offset < -level)
    return (bool(offset.max() > 0), bool(offset.min() < 0),
            bool(len(above) and len(below) and above[0] < below[0]))


def overshoot_verdict(fraction):
    """The verdict on "a small overshoot of the EP" for beta's overshoot as a fraction of the
    distance: confirmed within Fig. 2A's axis (:data:`SMALL_OVERSHOOT`), else not confirmed."""
    return CONFIRMED if 0 < fraction <= SMALL_OVERSHOOT else NOT_CONFIRMED


def _fig2_claims(r):
    ref, shortest = r.reference, r.shortest
    acceleration, deceleration = analysis.phase_durations(ref)
    offset = ref.beta - ref.theta
    bounds = ref.solver.active_bounds
    leads = [s for s in bounds if s.startswith("beta leads")]
    lags = [s for s in bounds if s.startswith("beta lags")]
    bursts = analysis.triphasic_bursts(ref)
    on = [s for s in bounds if s.startswith("N(t) at its upper bound")]
    peak_sigma = int(np.argmax(ref.sigma))
    slow = [p for p in r.ph_sweep if p.request.p_h == 1.0]
    agonist, antagonist = analysis.agonist_inputs(ref)
    lead, lag, ordered = n_shape(ref)
    items = [
        Claim("Fig. 2", "The fastest 36° movement at P_h = 1 takes about 0.2 s (Fig. 2: about "
              "220 ms).",
              f"Shortest feasible duration {shortest.duration:.4f} s ({shortest.infeasible:.4f} s "
              f"is infeasible), where J = {shortest.program.cost:.0f}; at 0.22 s J = {ref.cost:.0f}. "
              f"Confirmed if {_range_text(FASTEST_CONFIRMED)}, partly if "
              f"{_range_text(FASTEST_PARTLY)}.",
              fastest_movement_verdict(shortest.duration),
              "J diverges at the limit (beta must jump between the bounds of (10)), so "
              "we take 0.22 s, the paper's duration, as the reference of eqs. (16)-(17). "
              + _rest_limits(r)),
        Claim("Fig. 2", "Sigmoidal trajectory with a bell-shaped velocity profile.",
              f"theta rises monotonically from {_degrees(ref.request.p0)} to "
              f"{_degrees(ref.request.pf)}; one velocity peak, "
              f"{scaling.peak_velocity(ref):.2f} rad/s at {1000 * ref.t[np.argmax(ref.theta_dot)]:.0f} ms.",
              CONFIRMED if analysis.bell_shaped(ref) else NOT_CONFIRMED),
        Claim("Fig. 2", "The velocity is asymmetric: a shorter acceleration phase, a longer "
              "deceleration phase.",
              f"Acceleration {1000 * acceleration:.0f} ms, deceleration {1000 * deceleration:.0f} ms "
              "(5 % of peak velocity to the peak and back).",
              CONFIRMED if acceleration < deceleration else NOT_CONFIRMED),
        Claim("Fig. 2", "The torque that accelerates the joint is much larger than the torque "
              "that brakes it.",
              f"Torque +{ref.torque.max():.1f} / {ref.torque.min():.1f} N·m (ratio "
              f"{ref.torque.max() / -ref.torque.min():.1f}; much larger: at least 2).",
              CONFIRMED if ref.torque.max() > 2 * -ref.torque.min() else NOT_CONFIRMED),
        Claim("Fig. 2", "A greater agonist input starts the movement, a smaller antagonist input "
              "stops it.",
              f"Peak agonist input {agonist.max():.2f}, peak antagonist input {antagonist.max():.2f}.",
              CONFIRMED if agonist.max() > antagonist.max() else NOT_CONFIRMED),
        Claim("Fig. 2", "The equilibrium trajectory leads the joint, then lags behind it ('N' "
              "shape).",
              f"beta - theta from +{_degrees(offset.max())} ({1000 * ref.t[np.argmax(offset)]:.0f} ms) "
              f"to {_degrees(offset.min())} ({1000 * ref.t[np.argmin(offset)]:.0f} ms).",
              CONFIRMED if lead and lag and ordered else NOT_CONFIRMED),
        Claim("Fig. 2", "The equilibrium trajectory overshoots the final position at the end of "
              "the movement.",
              f"beta overshoots Pf by {_degrees(analysis.beta_overshoot(ref))}.",
              CONFIRMED if analysis.beta_overshoot(ref) > 0 else NOT_CONFIRMED),
        Claim("Fig. 2", "The equilibrium trajectory reaches the boundary of constraint (10) during "
              "both acceleration and deceleration.",
              f"|beta - theta| = 1/(2r) = {_degrees(ref.parameters.beta_offset_max)}: leading "
              f"during {_window_text(leads[0]) if leads else 'never'}, lagging during "
              f"{_window_text(lags[0]) if lags else 'never'}.",
              CONFIRMED if leads and lags else NOT_CONFIRMED),
        Claim("Fig. 2", "Triphasic muscle inputs: agonist burst, antagonist burst, agonist burst.",
              "Bursts at " + (_list([1000 * b for b in bursts], "{:.0f}") + " ms" if bursts else
                              "no triphasic pattern"),
              CONFIRMED if bursts else NOT_CONFIRMED),
        Claim("Fig. 2", "The optimal excitation is a three-pulse signal that sets the rhythm of the "
              "bursts.",
              f"{analysis.pulses(ref)} pulses; N(t) = P_h during {_window_text(on[0]) if on else '-'}.",
              CONFIRMED if analysis.pulses(ref) == 3 else NOT_CONFIRMED),
        Claim("Fig. 2", "Joint stiffness increases during the movement with the rhythm of the "
              "triphasic activity.",
              f"sigma rises from {ref.sigma[0]:.0f} to {ref.sigma.max():.0f} N·m/rad (at "
              f"{1000 * ref.t[peak_sigma]:.0f} ms) and returns to {ref.sigma[-1]:.0f} N·m/rad.",
              CONFIRMED if ref.sigma.max() > 2 * max(ref.sigma[0], ref.sigma[-1])
              and 0 < peak_sigma < len(ref.t) - 1 else NOT_CONFIRMED),
    ]
    if slow:
        items.append(Claim(
            "Fig. 2", "The overshoot of the equilibrium trajectory is less with slower movements.",
            f"Overshoot {_degrees(analysis.beta_overshoot(ref))} in 0.22 s, "
            f"{_degrees(analysis.beta_overshoot(slow[0]))} in {slow[0].request.duration:g} s "
            "(P_h = 1).",
            CONFIRMED if analysis.beta_overshoot(slow[0]) < analysis.beta_overshoot(ref)
            else NOT_CONFIRMED))
    return items


def _viscosity_verdict(with_b, without_b):
    """(verdict) on "X arises from the joint viscosity": with B = 0 the measure (per movement,
    positive) must fall to at most ASYMMETRY_LEFT of its value in every movement (partly: fall
    in every movement)."""
    if all(abs(w) <= ASYMMETRY_LEFT * abs(b) for b, w in zip(with_b, without_b)):
        return CONFIRMED
    if all(abs(w) < abs(b) for b, w in zip(with_b, without_b)):
        return PARTLY
    return NOT_CONFIRMED


def _movement_names(pairs):
    return [f"{p.request.duration:g} s, P_h = {p.request.p_h:g}" for p, _ in pairs]


def _discussion_claims(r):
    ref, pairs = r.reference, r.viscosity
    items = []
    names = _movement_names(pairs)

    def asymmetry(program):
        a, d = analysis.phase_durations(program)
        return (d - a) / (d + a)

    def imbalance(program):
        return program.torque.max() / -program.torque.min() - 1.0

    for measure, statement, what, why in (
            (asymmetry, "The asymmetry of the velocity profile arises from the joint viscosity "
             "(Sect. 5).", "velocity asymmetry (deceleration - acceleration) / sum",
             "Asymmetry of the phase durations (5 % of the peak velocity to the peak and back)."),
            (imbalance, "The imbalance of the accelerating and braking torques arises from the "
             "joint viscosity (Sect. 4.1).", "torque imbalance (accelerating / braking torque - 1)",
             "")):
        with_b = [measure(p) for p, _ in pairs]
        without_b = [measure(q) for _, q in pairs]
        items.append(Claim(
            "Fig. 2", statement,
            f"{what} with B = {ref.parameters.viscosity_ratio:g} sigma -> B = 0: "
            + "; ".join(f"{b:+.3f} -> {w:+.3f} ({name})"
                        for b, w, name in zip(with_b, without_b, names)) + ".",
            _viscosity_verdict(with_b, without_b),
            (why + f" Confirmed if B = 0 leaves at most {ASYMMETRY_LEFT:g} of it in every "
             "movement, partly if it falls in every one. The paper's sentences of Sects. 4.1 and "
             "5 make two claims: the torque imbalance and the velocity asymmetry are graded "
             "apart.").strip()))
    movements = [ref] + list(r.ph_sweep)
    rho = [analysis.stiffness_against_beta_rate(p) for p in movements]
    items.append(Claim(
        "Fig. 2", "When the equilibrium trajectory varies most (start and end of the movement) "
        "the joint stiffness is low; where it varies little (mid-movement) the stiffness is high "
        "(Sect. 5).",
        f"Rank correlation of |beta_dot| and sigma {rho[0]:+.2f} in Fig. 2, "
        f"{_list(rho[1:], '{:+.2f}')} in Fig. 4 (P_h = "
        f"{_list([p.request.p_h for p in r.ph_sweep], '{:g}')}).",
        CONFIRMED if max(rho) <= STIFFNESS_CORRELATION else PARTLY if max(rho) < 0
        else NOT_CONFIRMED,
        f"Confirmed if every correlation is at most {STIFFNESS_CORRELATION:g}, partly if all are "
        "negative."))
    overshoot = analysis.beta_overshoot(ref) / scaling.amplitude(ref)
    items.append(Claim(
        "Fig. 2", "The final overshoot of the equilibrium trajectory is small (Sect. 5).",
        f"beta overshoots Pf by {_degrees(analysis.beta_overshoot(ref))}, {overshoot:.2f} of the "
        f"36° distance (Fig. 2A's axis allows at most {SMALL_OVERSHOOT:g}).",
        overshoot_verdict(overshoot),
        "Beyond Fig. 2A's axis the curve would leave the paper's panel. The overshoot depends on "
        "the unstated boundary conditions: the end co-activation c(t_f) sets it (see the "
        "boundary-condition studies)."))
    return items


_RI_WHY = ("With delta = r (beta - theta), J = integral of sigma (theta_dot + delta_dot / r)^2: "
           "the term sigma theta_dot^2 does not depend on r and weighs more as r grows, so the "
           "invariance is exact only as r -> 0 (J -> integral of sigma delta_dot^2 / r^2) and "
           "the optimum drifts at large r.")


def _fig3_claims(r):
    sweep = r.ri_sweep
    gains = [p.parameters.r_f for p in sweep]
    base = sweep[gains.index(1.0)] if 1.0 in gains else r.reference
    others = [(g, p) for g, p in zip(gains, sweep) if p is not base]
    theta = [math.degrees(np.max(np.abs(p.theta - base.theta))) for _, p in others]
    inputs = [max(np.max(np.abs(p.u_f - base.u_f)), np.max(np.abs(p.u_e - base.u_e)))
              for _, p in others]
    sigma = [np.max(np.abs(p.sigma - base.sigma)) / base.sigma.max() for _, p in others]
    scaled = [np.max(np.abs(g * (p.beta - p.theta) - (base.beta - base.theta))) for g, p in others]
    excursion = [np.max(np.abs(p.beta - p.theta)) for p in sweep]
    costs = [p.cost for p in sweep]
    labels = _list([g for g, _ in others], "{:g}")

    def graded(values, good, fair):
        return CONFIRMED if max(values) < good else PARTLY if max(values) < fair else NOT_CONFIRMED

    return [
        Claim("Fig. 3", "RI gains from 0.5 to 5.0 have little effect on the kinematics.",
              f"Largest |theta - theta(r = 1)| for r = {labels}: {_list(theta, '{:.2f}')}°.",
              graded(theta, 1.0, 2.0), _RI_WHY),
        Claim("Fig. 3", "Joint stiffness, muscle inputs and excitation pulses are virtually "
              "unaffected by the RI gain.",
              f"Largest |u - u(r = 1)| for r = {labels}: {_list(inputs, '{:.2f}')} (peak u_f "
              f"{base.u_f.max():.2f}); largest sigma change {_list([100 * v for v in sigma], '{:.0f}')} %.",
              graded(inputs, 0.1, 0.25), _RI_WHY),
        Claim("Fig. 3", "A smaller gain needs a larger excursion of the equilibrium trajectory.",
              f"max |beta - theta| = {_list([math.degrees(e) for e in excursion], '{:.1f}')}° for "
              f"r = {_list(gains, '{:g}')} 1/rad.",
              *_trend(gains, excursion, -1, "r")),
        Claim("Fig. 3", "r (beta - theta) is invariant.",
              f"Largest |r (beta - theta) - (beta - theta)(r = 1)| for r = {labels}: "
              f"{_list(scaled, '{:.3f}')} (constraint (10) bounds it by 0.5).",
              graded(scaled, 0.05, 0.2), _RI_WHY),
        Claim("Fig. 3", "The cost decreases as the RI gain increases.",
              f"J = {_list(costs, '{:.4g}')} for r = {_list(gains, '{:g}')} 1/rad.",
              *_trend(gains, costs, -1, "r")),
    ]


def _fig4_claims(r):
    sweep, duration = r.ph_sweep, r.settings.slow_duration
    heights = [p.request.p_h for p in sweep]
    shaped = sum(analysis.bell_shaped(p) for p in sweep)
    triphasic = sum(analysis.triphasic_bursts(p) is not None for p in sweep)
    three = sum(analysis.pulses(p) == 3 for p in sweep)
    named = f"for P_h = {_list(heights, '{:g}')}"
    rows = [
        ("A greater pulse height induces a quicker acceleration.",
         "peak acceleration", [analysis.peak_acceleration(p) for p in sweep], "{:.0f}", " rad/s²", +1),
        ("Joint stiffness is elevated with increased pulse height.",
         "peak sigma", [p.sigma.max() for p in sweep], "{:.0f}", " N·m/rad", +1),
        ("Muscle activations are elevated with increased pulse height.",
         "peak agonist input", [analysis.agonist_inputs(p)[0].max() for p in sweep], "{:.2f}", "", +1),
        ("A greater pulse height elicits a higher level of co-contraction.",
         "peak co-contraction max min(u_f, u_e)", [analysis.co_contraction(p) for p in sweep],
         "{:.3f}", "", +1),
        ("The excitation pulses lengthen as the pulse height decreases.",
         "time N > P_h/2", [1000 * analysis.pulse_time(p) for p in sweep], "{:.0f}", " ms", -1),
        ("The cost decreases monotonically with increased pulse height.",
         "J", [p.cost for p in sweep], "{:.1f}", "", -1),
    ]
    items = [Claim("Fig. 4", f"Qualitative features are kept for every pulse height ({duration:g} s, "
                   "36°): triphasic inputs, bell-shaped velocity (three pulses).",
                   f"Of {len(sweep)} movements: {triphasic} triphasic, {shaped} bell-shaped, "
                   f"{three} with three pulses.",
                   CONFIRMED if triphasic == shaped == three == len(sweep) else PARTLY)]
    for statement, what, values, form, unit, sign in rows:
        items.append(Claim("Fig. 4", statement, f"{what} {_list(values, form)}{unit} {named}.",
                           *_trend(heights, values, sign, "P_h")))
    return items


def _phase_verdict(rising, falling, drawn_parts):
    """(verdict, mainly, spread_ok) on "deceleration phases line up, differences mainly in the
    acceleration phase"."""
    mainly = sum(a > d for a, d in drawn_parts)
    spread_ok = bool(np.ptp(rising) > PHASE_SPREAD_RATIO * np.ptp(falling))
    verdict = (CONFIRMED if spread_ok and mainly == len(drawn_parts) else
               PARTLY if spread_ok or mainly > len(drawn_parts) / 2 else NOT_CONFIRMED)
    return verdict, mainly


def best_pulse_height_verdict(tuned, interior):
    """The verdict on "the pulse height ... in the neighborhood of 0.3": confirmed within
    :data:`BEST_PH_TOLERANCE` of it, partly for another interior optimum, else not confirmed."""
    return (CONFIRMED if abs(tuned - BEST_PH) <= BEST_PH_TOLERANCE else
            PARTLY if interior else NOT_CONFIRMED)


def _fig5_claims(r):
    ref, sweep = r.reference, r.ph_sweep
    heights = [p.request.p_h for p in sweep]
    measures = {}
    for align in (False, True):
        fits = [scaling_error(p, ref, align) for p in sweep]
        parts = [analysis.phase_errors(p, ref, f) for p, f in zip(sweep, fits)]
        rising, falling = (np.array([part[i] for part in parts]) for i in (0, 1))
        drawn_parts = [part for p, part in zip(sweep, parts) if p.request.p_h in FIG5_SHOWN] or parts
        measures[align] = (fits, rising, falling, drawn_parts)
    ratios = [np.divide(*analysis.phase_durations(p)) for p in sweep]
    slopes = [analysis.rising_slope(p, ref) for p in sweep]

    def phase_text(align):
        fits, rising, falling, drawn_parts = measures[align]
        verdict, mainly = _phase_verdict(rising, falling, drawn_parts)
        return (f"Error before / after the reference's peak: {_list(rising, '{:.3f}')} / "
                f"{_list(falling, '{:.3f}')} for P_h = {_list(heights, '{:g}')}; spread "
                f"{np.ptp(rising):.3f} in acceleration, {np.ptp(falling):.3f} in deceleration; "
                f"acceleration error the larger for {mainly} of the {len(drawn_parts)} heights "
                "drawn in Fig. 5A."), verdict

    def drawn_best(align):
        fits = measures[align][0]
        drawn = [(h, f.error) for h, f in zip(heights, fits) if h in FIG5_SHOWN]
        if len(drawn) != len(FIG5_SHOWN):
            drawn = list(zip(heights, [f.error for f in fits]))
        pick = min(drawn, key=lambda item: item[1])[0]
        return (f"E = {_list([e for _, e in drawn], '{:.4f}')} for P_h = "
                f"{_list([h for h, _ in drawn], '{:g}')}: least at {pick:g}.",
                CONFIRMED if abs(pick - BEST_PH) < 1e-9 else NOT_CONFIRMED)

    def optimum(tuned, align):
        fits = measures[align][0]
        best = int(np.argmin([f.error for f in fits]))
        interior = 0 < best < len(sweep) - 1
        value = tuned.program.request.p_h
        return (f"E = {_list([f.error for f in fits], '{:.4f}')} for P_h = "
                f"{_list(heights, '{:g}')}: least at {heights[best]:g}"
                + ("" if interior else " (the sweep's edge)")
                + f"; the bounded search gives P_h = {value:.2f} (E = {tuned.fit.error:.4f}).",
                best_pulse_height_verdict(value, interior))

    literal_phase, literal_phase_verdict = phase_text(False)
    shifted_phase, shifted_phase_verdict = phase_text(True)
    literal_pick, literal_pick_verdict = drawn_best(False)
    shifted_pick, shifted_pick_verdict = drawn_best(True)
    literal_opt, literal_opt_verdict = optimum(r.fig5, False)
    shifted_opt, shifted_opt_verdict = optimum(r.fig5_shifted, True)
    check = (f" On {r.settings.check_intervals} intervals the literal tuning gives P_h = "
             f"{r.fig5_check.program.request.p_h:.2f} (E = {r.fig5_check.fit.error:.4f})."
             if r.fig5_check else "")
    starts = ("Started from P_h = " + ", ".join(f"{start:g}" for start in r.robustness.fig5)
              + ", the literal tuning ends at P_h = " + _list(r.robustness.fig5.values(), "{:.2f}")
              + "." if r.robustness else "")
    latency = [1000 * analysis.movement_onset(p) for p in sweep]
    optimum_why = " ".join(part for part in (
        "Confirmed within 0.05 of 0.3, partly for another interior optimum." + check, starts,
        f"Our slow movements start after a latency ({_list(latency, '{:.0f}')} ms) while N = 0 "
        "(the co-activation decays from its start value before beta moves); eqs. (16)-(17) "
        "from t = 0 count it as a shape difference, the time-shifted measure does not. The "
        "start co-activation c(0) decides it (see *Start and end apart*).") if part)
    return [
        Claim("Fig. 5", "After scaling, the deceleration phases line up very well; the "
              "differences are mainly in the acceleration phase.",
              literal_phase, literal_phase_verdict,
              f"Confirmed if the acceleration spread exceeds {PHASE_SPREAD_RATIO:g} times the "
              "deceleration spread and the acceleration error is the larger for every height "
              "drawn; partly if one of the two holds (or the second for most heights).",
              shifted_phase, shifted_phase_verdict),
        Claim("Fig. 5", "As the pulse height decreases, the rising edge rotates counterclockwise "
              "about the reference's.",
              f"Slope of the normalised rising edge (10-90 % of the peak) over the reference's "
              f"{_list(slopes, '{:.2f}')} for P_h = {_list(heights, '{:g}')} (acceleration / "
              f"deceleration time ratio {_list(ratios, '{:.2f}')}, reference "
              f"{np.divide(*analysis.phase_durations(ref)):.2f}).",
              *_rotation(heights, slopes)),
        Claim("Fig. 5", "Of the pulse heights drawn, 0.3 scales best with the reference.",
              literal_pick, literal_pick_verdict,
              f"Confirmed if 0.3 has the least E of the heights drawn in Fig. 5A "
              f"({_list(FIG5_SHOWN, '{:g}')}).",
              shifted_pick, shifted_pick_verdict),
        Claim("Fig. 5", "The pulse height that scales best is about 0.3.",
              literal_opt, literal_opt_verdict, optimum_why, shifted_opt, shifted_opt_verdict),
    ]


def _rotation(heights, slopes):
    """(verdict, why) on the counterclockwise rotation of the rising edge (see
    :data:`COUNTERCLOCKWISE`): the slopes must rise as P_h falls, about the reference's."""
    verdict, why = _trend(heights, slopes, COUNTERCLOCKWISE, "P_h")
    straddles = min(slopes) < 1.0 < max(slopes)
    if not straddles and verdict != NOT_CONFIRMED:
        verdict = PARTLY
        why = (why + " The edges do not turn about the reference's: every slope is on one side "
               "of it.").strip()
    return verdict, ("On Fig. 5's axes (t' right, V' up) a counterclockwise turn makes a rising "
                     "edge steeper: the slope must rise as P_h falls. The slope is the same "
                     "under the time shift. " + why).strip()


def _family_errors(family, reference, align):
    return [scaling_error(s.program, reference, align).error for s in family]


def _graded_if_scaled(items, errors, measure, keep=1):
    """``items`` with every verdict after the first ``keep`` claims replaced by NOT_COUNTED (the
    numbers and the verdict they would give kept in ``why``) if the family's largest scaling
    error is not below WELL_SCALED."""
    if max(errors) < WELL_SCALED:
        return items
    note = (f"Not counted: the paper states it of well-scaled movements, and this family's "
            f"{measure} scaling error reaches {max(errors):.3f} (well scaled: E < "
            f"{WELL_SCALED:g}).")
    return items[:keep] + [replace(c, verdict=NOT_COUNTED, why=f"{note} On these numbers: "
                                   f"{c.verdict}. {c.why}".strip()) for c in items[keep:]]


def _with_extension(literal, shifted):
    """The literal claims with the shifted family's text and verdict as their extension."""
    by_key = {c.key: c for c in shifted}
    return [replace(c, extension=by_key[c.key].ours, extension_verdict=by_key[c.key].verdict)
            if c.key in by_key else c for c in literal]


def _fig6_family(r, family, align):
    untuned = r.fast_sweep
    programs = [s.program for s in family]
    durations = [p.request.duration for p in programs]
    heights = [p.request.p_h for p in programs]
    errors = _family_errors(family, r.reference, align)
    plain = [scaling_error(p, r.reference, align).error for p in untuned]
    speeds = [scaling.peak_velocity(p) for p in programs]
    agonist = [analysis.agonist_inputs(p)[0].max() for p in programs]
    triphasic = sum(analysis.triphasic_bursts(p) is not None for p in programs)
    named = f"for t_f = {_list(durations, '{:g}')} s"
    items = [
        Claim("Fig. 6", "With the pulse height tuned, the scaled velocity profiles of 36° "
              "movements from 0.22 to 0.5 s superimpose well with the reference.",
              f"E = {_list(errors, '{:.4f}')} {named}, against {_list(plain, '{:.4f}')} with P_h = 1.",
              CONFIRMED if max(errors) < WELL_SCALED and all(e <= p + LOCAL_OPTIMA_E
                                                             for e, p in zip(errors, plain))
              else PARTLY if all(e <= p + LOCAL_OPTIMA_E for e, p in zip(errors, plain))
              else NOT_CONFIRMED,
              f"Well scaled: E < {WELL_SCALED:g} and no worse than P_h = 1 (within "
              f"{LOCAL_OPTIMA_E:g}, the spread of E between neighbouring local optima); partly "
              "if only the second holds."),
        Claim("Fig. 6", "The tuned pulse height decreases as the duration increases (the "
              "magnitude of muscle activation decreases with it).",
              f"P_h = {_list(heights, '{:.2f}')} {named}; peak agonist input "
              f"{_list(agonist, '{:.2f}')}.",
              *_trend(durations, heights, -1, "t_f")),
        Claim("Fig. 6", "As the movement duration increases, the joint stiffness decreases.",
              f"peak sigma {_list([p.sigma.max() for p in programs], '{:.0f}')} N·m/rad {named}.",
              *_trend(durations, [p.sigma.max() for p in programs], -1, "t_f")),
        Claim("Fig. 6", "The triphasic pattern of the muscle inputs is preserved.",
              f"{triphasic} of {len(programs)} movements triphasic.",
              CONFIRMED if triphasic == len(programs) else PARTLY),
        Claim("Fig. 6", "The pulses lengthen for a smaller pulse height.",
              f"time N > P_h/2 {_list([1000 * analysis.pulse_time(p) for p in programs], '{:.0f}')} "
              f"ms {named}.",
              *_trend(heights, [analysis.pulse_time(p) for p in programs], -1, "P_h")),
        Claim("Fig. 6", "A higher speed is associated with a greater agonist activation.",
              f"peak velocity {_list(speeds, '{:.2f}')} rad/s, peak agonist input "
              f"{_list(agonist, '{:.2f}')}.",
              *_trend(speeds, agonist, +1, "peak velocity")),
    ]
    return _graded_if_scaled(items, errors, "literal" if not align else "time-shifted")


def _fig6_claims(r):
    return _with_extension(_fig6_family(r, r.fig6, False), _fig6_family(r, r.fig6_shifted, True))


def _fig7_claims(r):
    items = _with_extension(
        _fig7_family_claims(r, r.fig7, "Fig. 7", "t_f tuned for scaling", False),
        _fig7_family_claims(r, r.fig7_shifted, "Fig. 7", "t_f tuned for scaling", True))
    if r.fig7_limit:
        how = f"t_f = {r.settings.near_limit:g} times the limit"
        items += _with_extension(
            _fig7_family_claims(r, r.fig7_limit, "Fig. 7, near the limit", how, False),
            _fig7_family_claims(r, r.fig7_limit, "Fig. 7, near the limit", how, True))
    return items


def _fig7_family_claims(r, family, figure, how, align):
    programs = [s.program for s in family]
    degrees = [math.degrees(scaling.amplitude(p)) for p in programs]
    durations = [p.request.duration for p in programs]
    errors = [scaling_error(p, r.reference, align).error for p in programs]
    speeds = [scaling.peak_velocity(p) for p in programs]
    agonist = [analysis.agonist_inputs(p)[0].max() for p in programs]
    accelerations = [analysis.initial_acceleration(p) for p in programs]
    stiffness = [p.sigma.max() for p in programs]
    limited = [d for d, p in zip(degrees, programs)
               if any(s.startswith("beta") for s in p.solver.active_bounds)]
    named = f"for {_list(degrees, '{:.0f}')}° ({how})"
    steps = np.diff(durations)
    duration_verdict = (CONFIRMED if np.all(steps > DURATION_STEP) else
                        PARTLY if _rank_correlation(degrees, durations) >= TREND_STRONG
                        else NOT_CONFIRMED)
    pulse_times = [analysis.pulse_time(p) for p in programs]
    spread = [np.ptp(v) / min(v) for v in (stiffness, agonist)]
    triphasic = sum(analysis.triphasic_bursts(p) is not None for p in programs)
    scaled = Claim(
        figure, f"At a fixed pulse height ({r.settings.fig7_pulse_height:g}), movements of 24° to "
        "72° with tuned durations are well scaled: a larger distance needs no greater pulse height.",
        f"E = {_list(errors, '{:.4f}')} {named}.",
        CONFIRMED if max(errors) < WELL_SCALED else NOT_CONFIRMED,
        f"Well scaled: E < {WELL_SCALED:g}.")
    items = [
        scaled,
        Claim(figure, "All movements have the same rate of initial acceleration (fixed pulse "
              "amplitude).",
              f"acceleration {1000 * analysis.INITIAL_DELAY:.0f} ms after the first pulse starts "
              f"{_list(accelerations, '{:.0f}')} rad/s² {named} (ratio "
              f"{max(accelerations) / min(accelerations):.2f}; same if at most {SAME_RATE:g}).",
              CONFIRMED if max(accelerations) <= SAME_RATE * min(accelerations) else NOT_CONFIRMED,
              "" if max(accelerations) <= SAME_RATE * min(accelerations) else
              "By the model's exact amplitude scaling (see *Where we differ, and why*), where "
              "(10) is inactive the acceleration grows in proportion to the distance; only the "
              "normalised profiles coincide."),
        Claim(figure, "For movements of a larger distance the movement duration is increased.",
              f"t_f = {_list(durations, '{:.3f}')} s {named}; constraint (10) active for "
              f"{_list(limited, '{:.0f}') or 'none'}°.",
              duration_verdict,
              f"Confirmed if every step in distance lengthens t_f by more than {DURATION_STEP:g} s "
              f"(the tuning's tolerance), partly if the rank correlation is at least "
              f"{TREND_STRONG:g}. By the amplitude scaling the tuned duration is the same for "
              "every distance until (10) becomes active; only then must the movement take "
              "longer."),
        Claim(figure, "The duration of the excitation pulses increases with the distance.",
              f"time N > P_h/2 {_list([1000 * t for t in pulse_times], '{:.0f}')} ms {named}.",
              *_trend(degrees, pulse_times, +1, "the distance",
                      "The same amplitude scaling gives the same N(t), hence the same pulses, "
                      "wherever the durations agree.")),
        Claim(figure, "The triphasic pattern holds for every amplitude.",
              f"{triphasic} of {len(programs)} movements triphasic {named}.",
              CONFIRMED if triphasic == len(programs) else PARTLY if triphasic else NOT_CONFIRMED),
        Claim(figure, "The joint stiffness and the magnitude of muscle activation are slightly "
              "different for a greater distance.",
              f"peak sigma {_list(stiffness, '{:.1f}')} N·m/rad, peak agonist input "
              f"{_list(agonist, '{:.2f}')} {named}: relative spreads {spread[0]:.2f} and "
              f"{spread[1]:.2f}.",
              CONFIRMED if 0 < max(spread) <= SLIGHT else PARTLY if min(spread) <= SLIGHT
              else NOT_CONFIRMED,
              f"Slightly different: both relative spreads (max - min) / min at most {SLIGHT:g}. "
              "sigma is exactly the same wherever (10) is inactive and the durations agree, by "
              "the amplitude scaling; the inputs grow with the distance."),
        Claim(figure, "A higher speed is associated with a greater agonist activation.",
              f"peak velocity {_list(speeds, '{:.2f}')} rad/s, peak agonist input "
              f"{_list(agonist, '{:.2f}')} {named}.",
              *_trend(speeds, agonist, +1, "peak velocity")),
    ]
    measure = "literal" if not align else "time-shifted"
    if figure != "Fig. 7":  # the project's own family: the paper's four statements on it
        return _graded_if_scaled(items[1:5], errors, measure, keep=0)
    return _graded_if_scaled(items, errors, measure)
