"""The boundary-condition study: what the paper leaves open at the ends of a movement.

Eq. (15) fixes X(0) and X(t_f) without stating the postures' co-activation, and eqs. (16)-(17)
normalise against "the fastest movement with P_h = 1" without saying how close to the
feasibility limit it is. Each :class:`Variant` is one choice (c_rest, the boundary co-activation
of :class:`~elbow_motor_program.core.planning.ocp.MovementRequest`, the reference duration); for each
:func:`study_variant` measures what decides how well the paper is reproduced (a
:class:`VariantResult`), and :func:`score` counts the paper's statements it meets.
"""

from dataclasses import dataclass
import math

import numpy as np

from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.planning.scaling import REFERENCE, scaling_error
from elbow_motor_program.reproduction import analysis

D = math.radians

#: Fig. 2's axis ranges in the paper: (quantity, low, high, unit). A reproduction whose Fig. 2
#: leaves one of them draws a curve off the paper's panel.
FIG2_AXES = (
    ("peak velocity", 0.0, 7.0, "rad/s"),        # Fig. 2B: 0-7 rad/s
    ("peak torque", 0.0, 25.0, "N·m"),            # Fig. 2C: -5 to 25 N·m
    ("lowest torque", -5.0, 0.0, "N·m"),
    ("peak sigma", 0.0, 80.0, "N·m/rad"),         # Fig. 2D: 0-80 N·m/rad
    ("peak u_f", 0.0, 0.8, "-"),                  # Fig. 2E: -0.4 to 0.8
    ("peak u_e", 0.0, 0.4, "-"),
)

#: "the pulse height ... should be in the neighborhood of 0.3" (Sect. 4.3): a best P_h within
#: this distance of 0.3 reproduces it.
BEST_PH_PAPER, BEST_PH_TOLERANCE = 0.3, 0.05

#: "Movements of very fast speed, about 0.2 (s) in duration" (Sect. 3.3); "a duration of about
#: 220 ms" (Fig. 2): the feasibility limit of the reference movement should lie in this range [s].
FASTEST_RANGE = (0.19, 0.225)

#: "RI gains from 0.5 to 5.0 have little effect on the movement kinematics" (Sect. 4.2): theta at
#: r = 5 within this many degrees of theta at r = 1.
RI_DRIFT_DEG = 1.0

#: Pulse heights of the study's Fig. 4 sweep (36 deg in 0.4 s), finer than Fig. 4's.
STUDY_HEIGHTS = tuple(round(1.0 - 0.05 * i, 2) for i in range(17))  # 1.0 ... 0.2
STUDY_DURATION = 0.4


@dataclass(frozen=True)
class Variant:
    """One choice of what the paper leaves open.

    Attributes:
        label: how the report names it.
        c_rest: resting co-activation [-] (ModelParameters.c_rest).
        ends: MovementRequest.coactivation_ends ("rest" or "free_equal").
        reference: the reference duration t_ref [s], or "limit" (the feasibility limit itself).
            Where 0.22 s is infeasible, 0.25 s is used instead.
    """

    label: str
    c_rest: float = 0.1
    ends: str = "rest"
    reference: object = 0.22


#: The variants of the study (issue 12, item 1).
VARIANTS = (
    Variant("c_rest = 0.05", c_rest=0.05),
    Variant("c_rest = 0.06", c_rest=0.06),
    Variant("c_rest = 0.07", c_rest=0.07),
    Variant("c_rest = 0.08", c_rest=0.08),
    Variant("c_rest = 0.09", c_rest=0.09),
    Variant("c_rest = 0.1 (rest at both ends)", c_rest=0.1),
    Variant("free but equal co-activation at both ends", ends="free_equal"),
    Variant("c_rest = 0.1, t_ref at the feasibility limit", reference="limit"),
    Variant("c_rest = 0.1, t_ref = 0.25 s", reference=0.25),
)

#: The documented default: rest at both ends with c_rest = 0.1, the reference at 0.22 s.
DEFAULT_VARIANT = VARIANTS[5]

#: The variants the quick test set recomputes (the default and the free ends).
QUICK_VARIANTS = (DEFAULT_VARIANT, VARIANTS[6])

#: Why the default stays (formatted with the study's numbers by the report).
DEFAULT_REASON = (
    "We keep it. The criteria the best row ({best}) gains over it are marginal: the default's "
    "peak sigma of {sigma:.1f} N·m/rad leaves Fig. 2D's axis (80) by {sigma_excess:.1f} %, and "
    "its theta drift at r = 5 of {drift:.2f}° exceeds the {drift_limit:g}° threshold by "
    "{drift_excess:.2f}° and is not monotone in c_rest (the optimum's structure changes with the "
    "time (10) is active). With c(0) = c(t_f) the discrepancies that matter are not resolved "
    "by any choice: the best P_h under the shifted measure is at least {lowest_ph:.2f} in every "
    "rest row ({best_ph:.2f} for the best row, {default_ph:.2f} for the default), the literal "
    "measure prefers P_h = {literal_ph:.2f}, the smallest of the sweep, in every rest row, and "
    "every slow program keeps its quiet start (apart, c(0) = 0 removes it: *Start and end "
    "apart*). Free but equal co-activation fits worst: its reference "
    "chooses c = {free_c:.2f} at the ends, which raises Fig. 2's peak stiffness to {free_sigma:.0f} "
    "N·m/rad and makes 36° feasible in {free_limit:.3f} s. Changing c_rest would also move the "
    "plant's rest-stability limit and every number documented for the default; the other "
    "choices stay selectable (`ModelParameters.c_rest`, `MovementRequest.coactivation_ends`).")


def default_reason(study):
    """:data:`DEFAULT_REASON` with the study's numbers ("" without the default or free row)."""
    default = next((x for x in study if x.variant == DEFAULT_VARIANT), None)
    free = next((x for x in study if x.variant.ends == "free_equal"), None)
    if default is None or free is None:
        return ""
    best = max(study, key=score)
    rest = [x for x in study if x.variant.ends == "rest"]
    sigma = default.magnitudes["peak sigma"]
    return DEFAULT_REASON.format(
        best=best.variant.label, sigma=sigma, sigma_excess=max(0.0, 100 * (sigma / 80.0 - 1)),
        drift=default.ri_drift_deg, drift_limit=RI_DRIFT_DEG,
        drift_excess=default.ri_drift_deg - RI_DRIFT_DEG,
        lowest_ph=min(x.best_shifted for x in rest), best_ph=best.best_shifted,
        default_ph=default.best_shifted, literal_ph=max(x.best_literal for x in rest),
        free_c=free.end_coactivation, free_sigma=free.magnitudes["peak sigma"],
        free_limit=free.limit)


@dataclass
class VariantResult:
    """What :func:`study_variant` measured for one :class:`Variant` (SI units)."""

    variant: Variant
    limit: float              # shortest feasible duration of 36 deg at P_h = 1 [s]
    t_ref: float              # the reference duration used [s]
    end_coactivation: float   # c at both ends of the reference [-]
    magnitudes: dict          # FIG2_AXES quantity -> value of the reference
    constraint10_ms: float    # time |beta - theta| is at the bound of (10) in the reference [ms]
    quiet_ms: dict            # P_h -> quiet start (N = 0 from t = 0) at 0.4 s [ms]
    heights: list             # the sweep's P_h
    shifted: list             # scaling error with the fitted shift, per P_h
    literal: list             # scaling error of the literal eqs. (16)-(17), per P_h
    ri_drift_deg: float       # max |theta(r = 5) - theta(r = 1)| of the reference [deg]
                              # (r = 5: the least J of a cold start and warm starts from r = 1, 4)
    ri_offset_drift: float    # max |5 (beta - theta)(r = 5) - (beta - theta)(r = 1)| [-]
    overshoot_deg: float      # beta's overshoot of Pf in the reference [deg]
    solves: int

    @property
    def best_shifted(self):
        return best_height(self.heights, self.shifted)

    @property
    def best_literal(self):
        return best_height(self.heights, self.literal)

    def outside_axes(self):
        """The FIG2_AXES quantities the reference leaves the paper's axis range with."""
        return [name for name, low, high, _ in FIG2_AXES
                if not low <= self.magnitudes[name] <= high]


def best_height(heights, errors):
    """The P_h of least error: the vertex of the parabola through the grid minimum and its two
    neighbours (the grid point itself at the sweep's edge)."""
    order = np.argsort(heights)
    h, e = np.asarray(heights)[order], np.asarray(errors)[order]
    i = int(np.argmin(e))
    if i in (0, len(h) - 1):
        return float(h[i])
    a, b, _ = np.polyfit(h[i - 1:i + 2], e[i - 1:i + 2], 2)
    return float(np.clip(-b / (2 * a), h[i - 1], h[i + 1])) if a > 0 else float(h[i])


def constraint10_time(program):
    """Total time beta - theta is at either bound of (10) [s] (intervals with both ends there)."""
    p = program.parameters
    offset = program.beta - program.theta
    at = (offset >= p.beta_offset_max - 1e-4) | (offset <= p.beta_offset_min + 1e-4)
    return float(np.sum(np.diff(program.t)[at[:-1] & at[1:]]))


def fig2_magnitudes(program):
    return {"peak velocity": float(np.max(program.theta_dot)),
            "peak torque": float(program.torque.max()),
            "lowest torque": float(program.torque.min()),
            "peak sigma": float(program.sigma.max()),
            "peak u_f": float(program.u_f.max()), "peak u_e": float(program.u_e.max())}


def robust_plan(planner, request, params, neighbours):
    """Multi-start: ``request`` solved cold and warm-started from each of ``neighbours``; returns
    the converged program of least J and the number of solves."""
    found = [planner.plan(request, params, verify=False)]
    found += [planner.plan(request, params, warm_start=n, verify=False) for n in neighbours]
    converged = [p for p in found if p.solver.converged] or found
    return min(converged, key=lambda p: p.cost), len(found)


def study_variant(planner, variant, params=ModelParameters(), heights=STUDY_HEIGHTS):
    """Measure one :class:`Variant` (on the base ``params``) on ``planner`` (see
    :class:`VariantResult`)."""
    params = params.replace(c_rest=variant.c_rest)
    p0, pf = REFERENCE.p0, REFERENCE.pf
    solves = 0
    limit = analysis.shortest_duration(planner, p0, pf, 1.0, params, coactivation_ends=variant.ends)
    solves += limit.solves
    if variant.reference == "limit":
        reference = limit.program
    else:
        t_ref = variant.reference if limit.duration <= variant.reference else 0.25
        reference = planner.plan(MovementRequest(p0, pf, 1.0, t_ref, variant.ends), params,
                                 warm_start=limit.program)
        solves += 1
    slow = MovementRequest(p0, pf, 1.0, STUDY_DURATION, variant.ends)
    sweep = analysis.sweep(planner, slow, "p_h", heights, params, verify=False)
    solves += len(sweep)
    fast_r5, tries = robust_plan(planner, reference.request, params.replace(r_f=5.0, r_e=5.0),
                                 [reference] + analysis.sweep(
                                     planner, reference.request, "ri_gain", (2.0, 3.0, 4.0),
                                     params, verify=False, warm_start=reference)[-1:])
    solves += 3 + tries
    offset = reference.beta - reference.theta
    return VariantResult(
        variant=variant, limit=limit.duration, t_ref=reference.request.duration,
        end_coactivation=float(reference.c[0]), magnitudes=fig2_magnitudes(reference),
        constraint10_ms=1000 * constraint10_time(reference),
        quiet_ms={p.request.p_h: 1000 * analysis.quiet_start(p) for p in sweep},
        heights=list(heights),
        shifted=[scaling_error(p, reference).error for p in sweep],
        literal=[scaling_error(p, reference, align=False).error for p in sweep],
        ri_drift_deg=math.degrees(float(np.max(np.abs(fast_r5.theta - reference.theta)))),
        ri_offset_drift=float(np.max(np.abs(5.0 * (fast_r5.beta - fast_r5.theta) - offset))),
        overshoot_deg=math.degrees(analysis.beta_overshoot(reference)),
        solves=solves)


def criteria(result):
    """{statement: met} for the paper's statements the variants decide."""
    low, high = FASTEST_RANGE
    return {
        f"fastest 36° in {low:g}-{high:g} s": low <= result.limit <= high,
        f"best P_h (shifted) within {BEST_PH_TOLERANCE:g} of 0.3":
            abs(result.best_shifted - BEST_PH_PAPER) <= BEST_PH_TOLERANCE,
        f"best P_h (literal) within {BEST_PH_TOLERANCE:g} of 0.3":
            abs(result.best_literal - BEST_PH_PAPER) <= BEST_PH_TOLERANCE,
        "Fig. 2 within the paper's axes": not result.outside_axes(),
        "(10) active": result.constraint10_ms > 0,
        f"theta(r = 5) within {RI_DRIFT_DEG:g}°": result.ri_drift_deg <= RI_DRIFT_DEG,
    }


def score(result):
    """How many of :func:`criteria` the variant meets."""
    return sum(criteria(result).values())


def run_study(runner, variants=VARIANTS):
    """Every variant on ``runner`` (a ParallelRunner), one task each; returns VariantResults."""
    pending = [runner.submit(study_variant, variant=v) for v in variants]
    return [work.result() for work in pending]


def table(results):
    """The study as markdown table lines."""
    lines = ["| Variant | fastest 36° (s) | t_ref (s) | c at the ends | quiet start at 0.4 s, "
             "P_h = 1 / 0.3 (ms) | best P_h: shifted / literal | E at best: shifted / literal | "
             "Fig. 2: peak v, torque, peak sigma, u_f, u_e | outside the paper's axes | (10) "
             "active (ms) | theta drift at r = 5 (°) | r (beta − theta) drift at r = 5 | beta "
             "overshoot (°) | criteria met |",
             "|---" * 14 + "|"]
    for r in results:
        m = r.magnitudes
        quiet = f"{r.quiet_ms.get(1.0, math.nan):.0f} / {r.quiet_ms.get(0.3, math.nan):.0f}"
        lines.append(
            f"| {r.variant.label} | {r.limit:.4f} | {r.t_ref:.4f} | {r.end_coactivation:.3f} | "
            f"{quiet} | {r.best_shifted:.2f} / {r.best_literal:.2f} | "
            f"{min(r.shifted):.4f} / {min(r.literal):.3f} | "
            f"{m['peak velocity']:.2f}, {m['peak torque']:+.1f} / {m['lowest torque']:+.1f}, "
            f"{m['peak sigma']:.0f}, {m['peak u_f']:.2f}, {m['peak u_e']:.2f} | "
            f"{', '.join(r.outside_axes()) or 'none'} | {r.constraint10_ms:.0f} | "
            f"{r.ri_drift_deg:.2f} | {r.ri_offset_drift:.3f} | {r.overshoot_deg:.1f} | "
            f"{score(r)} of {len(criteria(r))} |")
    return lines


# --- The start and end co-activation apart (issue 20, item 2) -------------------------------------

#: c(0) of the 2-D study (None: chosen by the optimisation within [0, P_h]).
ENDS_STARTS = (0.0, 0.025, 0.05, None)
#: c(t_f) of the 2-D study.
ENDS_FINALS = (0.1, 0.15, 0.2, 0.25)
#: The study's (c(0), c(t_f)) pairs: the default rest ends (c_rest = 0.1 at both), then every
#: combination.
ENDS_GRID = ((0.1, 0.1),) + tuple((c0, cf) for cf in ENDS_FINALS for c0 in ENDS_STARTS)

#: Fig. 2D as far as this copy of the paper shows it. The paper is available here as text only:
#: its extraction keeps Fig. 2D's axis (0-80 N*m/rad, ticks every 20) and legend (joint, flexor
#: and extensor stiffness) but not the curves, so sigma(0) and sigma(t_f) cannot be read off
#: it. None until someone reads them from the printed figure: with a reading, the study adds a
#: row pinned at c = sigma / (kappa_f + kappa_e) (at rest a_f = a_e = c / 2, so sigma = 250 c).
FIG2D_READING = None


def coactivation_at_rest(sigma, params=ModelParameters()):
    """The co-activation of a rest posture of joint stiffness ``sigma`` [N*m/rad]: sigma =
    kappa_f c / 2 + kappa_e c / 2 (250 c with Table 1)."""
    return 2.0 * sigma / (params.kappa_f + params.kappa_e)


@dataclass
class EndsResult:
    """What :func:`study_ends` measured for one (c(0), c(t_f)) pair (SI units)."""

    ends: tuple
    limit: float              # shortest feasible duration of 36 deg at P_h = 1 [s]
    reference: object         # the Fig. 2 movement (0.22 s) with these ends
    heights: list             # the Fig. 4 sweep's P_h (those with P_h >= c(t_f))
    literal: list             # literal eqs. (16)-(17) scaling error, per P_h
    shifted: list             # time-shifted scaling error, per P_h
    rising: list              # literal error before the reference's peak, per P_h
    falling: list             # literal error after it, per P_h
    slopes: list              # rising-edge slope over the reference's, per P_h
    quiet_ms: dict            # P_h -> quiet start of the 0.4 s movement [ms]
    solves: int

    @property
    def label(self):
        c0, cf = self.ends
        return f"c(0) = {'free' if c0 is None else f'{c0:g}'}, c(t_f) = {cf:g}"

    @property
    def start_coactivation(self):
        return float(self.reference.c[0])

    @property
    def overshoot(self):
        """beta's overshoot of Pf in the reference, as a fraction of the distance."""
        return analysis.beta_overshoot(self.reference) / abs(REFERENCE.pf - REFERENCE.p0)

    @property
    def best_literal(self):
        return best_height(self.heights, self.literal)

    @property
    def best_shifted(self):
        return best_height(self.heights, self.shifted)


def study_ends(planner, ends, params=ModelParameters(), heights=STUDY_HEIGHTS):
    """Measure one (c(0), c(t_f)) pair (see :class:`EndsResult`): the feasibility limit and the
    reference, and the Fig. 4 sweep at 0.4 s over the ``heights`` that can reach c(t_f)."""
    p0, pf = REFERENCE.p0, REFERENCE.pf
    limit = analysis.shortest_duration(planner, p0, pf, 1.0, params, coactivation_ends=ends)
    reference = planner.plan(MovementRequest(p0, pf, 1.0, REFERENCE.duration, ends), params,
                             warm_start=limit.program)
    heights = [h for h in heights if h >= ends[1]]
    slow = MovementRequest(p0, pf, 1.0, STUDY_DURATION, ends)
    sweep = analysis.sweep(planner, slow, "p_h", heights, params, verify=False)
    fits = [scaling_error(p, reference, align=False) for p in sweep]
    parts = [analysis.phase_errors(p, reference, f) for p, f in zip(sweep, fits)]
    return EndsResult(
        ends=ends, limit=limit.duration, reference=reference, heights=heights,
        literal=[f.error for f in fits], shifted=[scaling_error(p, reference).error for p in sweep],
        rising=[a for a, _ in parts], falling=[d for _, d in parts],
        slopes=[analysis.rising_slope(p, reference) for p in sweep],
        quiet_ms={p.request.p_h: 1000 * analysis.quiet_start(p) for p in sweep},
        solves=limit.solves + 1 + len(sweep))


#: The heights of Fig. 5A (the four the paper draws).
_DRAWN = (1.0, 0.6, 0.3, 0.2)


def ends_criteria(result):
    """{statement: met} on the literal measures and Fig. 2's shape for one pair."""
    from elbow_motor_program.reproduction import claims
    ref = result.reference
    low, high = FASTEST_RANGE
    drawn = [i for i, h in enumerate(result.heights) if h in _DRAWN]
    mainly = all(result.rising[i] > result.falling[i] for i in drawn) if drawn else False
    spread = np.ptp(result.rising) > claims.PHASE_SPREAD_RATIO * np.ptp(result.falling)
    verdict, _ = claims._rotation(result.heights, result.slopes)
    bounds = ref.solver.active_bounds
    lead_lag = (any(s.startswith("beta leads") for s in bounds)
                and any(s.startswith("beta lags") for s in bounds))
    shape = (analysis.pulses(ref) == 3 and analysis.triphasic_bursts(ref) is not None
             and all(claims.n_shape(ref)))
    magnitudes = fig2_magnitudes(ref)
    inside = all(lo <= magnitudes[name] <= hi for name, lo, hi, _ in FIG2_AXES)
    return {
        f"fastest 36° in {low:g}-{high:g} s": low <= result.limit <= high,
        "literal best P_h within 0.05 of 0.3": abs(result.best_literal - BEST_PH_PAPER)
        <= BEST_PH_TOLERANCE and result.best_literal > min(result.heights),
        "literal: deceleration lines up, acceleration differs": bool(mainly and spread),
        "rising edge counterclockwise": verdict == claims.CONFIRMED,
        "Fig. 2 within the paper's axes": inside,
        "small overshoot (within Fig. 2A)": 0 < result.overshoot <= claims.SMALL_OVERSHOOT,
        "(10) active leading and lagging": lead_lag,
        "N shape, three pulses, triphasic": shape,
    }


def ends_score(result):
    return sum(ends_criteria(result).values())


def ends_table(results):
    """The 2-D study as markdown table lines."""
    lines = ["| c(0) | c(t_f) | sigma(0), sigma(t_f) (N·m/rad) | fastest 36° (s) | quiet start "
             "at 0.4 s, P_h = 1 / 0.3 (ms) | literal E over P_h (min-max) | best P_h: literal / "
             "shifted | literal error before / after the peak, P_h = 0.3 | rising-edge slopes, "
             "P_h = 1 -> lowest | Fig. 2: peak sigma, torque, overshoot (of the distance) | "
             "criteria met |", "|---" * 11 + "|"]
    for r in results:
        c0, cf = r.ends
        ref = r.reference
        i = r.heights.index(0.3) if 0.3 in r.heights else None
        phase = f"{r.rising[i]:.3f} / {r.falling[i]:.3f}" if i is not None else "—"
        quiet = (f"{r.quiet_ms.get(1.0, math.nan):.0f} / "
                 f"{r.quiet_ms[0.3]:.0f}" if 0.3 in r.quiet_ms else
                 f"{r.quiet_ms.get(1.0, math.nan):.0f} / —")
        lines.append(
            f"| {'free: ' + f'{r.start_coactivation:.3f}' if c0 is None else f'{c0:g}'} | {cf:g} | "
            f"{ref.sigma[0]:.1f}, {ref.sigma[-1]:.1f} | {r.limit:.4f} | {quiet} | "
            f"{min(r.literal):.3f}-{max(r.literal):.3f} | {r.best_literal:.2f} / "
            f"{r.best_shifted:.2f} | {phase} | {r.slopes[0]:.2f} -> {r.slopes[-1]:.2f} | "
            f"{ref.sigma.max():.0f}, {ref.torque.max():+.1f} / {ref.torque.min():+.1f}, "
            f"{r.overshoot:.2f} | {ends_score(r)} of {len(ends_criteria(r))} |")
    return lines


def ends_section(results):
    """The report's *Start and end apart* section ([] without the study)."""
    study = results.ends_study
    if not study:
        return []
    from elbow_motor_program.core.planning.request import COACTIVATION_PRESETS
    best = max(study, key=ends_score)
    criteria = "; ".join(ends_criteria(study[0]))
    lines = [
        "## Start and end apart",
        "",
        "The study above ties c(0) to c(t_f). Here they are apart: every pair of c(0) in "
        f"{{{', '.join('free' if c is None else f'{c:g}' for c in ENDS_STARTS)}}} and c(t_f) in "
        f"{{{', '.join(f'{c:g}' for c in ENDS_FINALS)}}} (`MovementRequest.coactivation_ends = "
        "(c0, cf)`; free: chosen by the optimisation within [0, P_h]), each end a rest posture "
        "at its co-activation, the reference at 0.22 s and Fig. 4's sweep at 0.4 s with the same "
        f"ends over P_h = {min(STUDY_HEIGHTS):g}-{max(STUDY_HEIGHTS):g} where P_h >= c(t_f) (c "
        "follows N <= P_h: a lower P_h cannot reach c(t_f)). Scored on the literal measures and "
        f"on Fig. 2's shape: {criteria}.",
        "",
        "Fig. 2D cannot pin the ends here: this copy of the paper is its text, which keeps Fig. "
        "2D's axis (0-80 N·m/rad) and legend but not its curves, so sigma(0) and sigma(t_f) "
        "cannot be read off it (`boundary.FIG2D_READING` is None; with a reading, c = sigma / "
        "250 at rest pins both ends). The free c(0) is the model's own answer instead: the "
        "optimisation sets it to "
        f"{_list(sorted({round(x.start_coactivation, 3) for x in study if x.ends[0] is None}))} "
        "whatever c(t_f).",
        "",
    ] + ends_table(study) + [""]
    rest = next((x for x in study if x.ends == (0.1, 0.1)), None)
    text = (f"**Best pair: {best.label}** ({ends_score(best)} of {len(ends_criteria(best))}"
            + (f"; the default rest ends meet {ends_score(rest)}). " if rest else "). "))
    if COACTIVATION_PRESETS:
        text += "Offered as " + ", ".join(
            f"the preset `{name}` = (c(0) = {c0:g}, c(t_f) = {cf:g})"
            for name, (c0, cf) in COACTIVATION_PRESETS.items())
        text += (" (`coactivation_ends`: planner, `elbow-motor-program plan --ends`, the "
                 "service's `coactivation_ends` field, `library build --ends`). ")
    lines += [text + PRESET_REASON, ""]
    return lines


def _list(values):
    return ", ".join(f"{v:g}" for v in values)


#: Where the preset's evidence continues: every claim graded under it (the report's next part).
PRESET_REASON = "Every claim graded again under it, and why the default stays: below."
