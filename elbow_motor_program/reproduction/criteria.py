"""The rival criteria on the same plant (issue 20, item 3): is the minimal effort criterion the
one that "best characterizes the objective of movement planning" (abstract)?

Each criterion of :mod:`elbow_motor_program.core.planning.criteria` plans the Fig. 2 movement
and the Fig. 4 sweep (36 deg in 0.4 s over P_h) on the same plant, constraints and boundary
conditions, each program verified by the independent re-simulation like the default (a
program counts only if ``success``). :func:`features` then asks of each criterion the paper's
qualitative features. Solves are warm-started from the effort criterion's programs (the
rivals' NLPs are flat in directions the effort fixes: cold, minimum jerk at P_h = 0.3 stopped at
1000 iterations; warm, it converges in 74).

Constant stiffness (Hasan 1986) holds N(t), hence sigma, at the ends' co-activation; its Fig. 2
movement uses the best constant stiffness, the least J over :data:`CONSTANT_COACTIVATIONS`
(with c_rest the 36 deg movement in 0.22 s is infeasible), its sweep the boundary choice in
force.
"""

from dataclasses import dataclass, field
import math

import numpy as np

from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.criteria import CRITERIA, UNITS
from elbow_motor_program.core.planning.options import SolverOptions
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.planning.scaling import REFERENCE, reference_request, scaling_error
from elbow_motor_program.reproduction import analysis

#: The criteria the reproduction compares: the paper's, then its rivals.
RIVALS = CRITERIA

#: Co-activations scanned for the best constant stiffness of the Fig. 2 movement.
CONSTANT_COACTIVATIONS = (0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)

#: A scaling error that varies over the sweep by less than this [-] is flat: P_h does not
#: shape the movement (local optima of the NLP move E by up to 0.002, docs/reproduction.md).
FLAT_ERROR = 0.005

#: The Fig. 4 sweep's pulse heights (those of Fig. 4).
SWEEP_HEIGHTS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)

NAMES = {"effort": "minimal effort (the paper's, J = ∫ σ β̇² dt)",
         "jerk": "minimum jerk (Hogan 1984)",
         "torque_change": "minimum torque change (Uno et al. 1989)",
         "muscle_inputs": "minimum squared muscle inputs ∫ (u_f² + u_e²) dt",
         "constant_stiffness": "constant stiffness (Hasan 1986)"}


def options_for(criterion, options=SolverOptions()):
    """``options`` with ``criterion``."""
    from dataclasses import replace
    return replace(options, criterion=criterion)


@dataclass
class CriterionResult:
    """The programs of one criterion (see :func:`study_criterion`)."""

    criterion: str
    reference: object                 # Fig. 2 (0.22 s, P_h = 1)
    sweep: list                       # Fig. 4 (0.4 s), one program per P_h
    constant_coactivation: float = math.nan   # the best constant c (constant stiffness only)
    scanned: dict = field(default_factory=dict)  # c -> J of the Fig. 2 movement (idem)

    @property
    def programs(self):
        return [self.reference] + list(self.sweep)


def _effort_programs(intervals, params, coactivation_ends, heights, duration):
    from elbow_motor_program.core.planning.service import planner_for
    effort = planner_for(intervals)
    reference = effort.plan(reference_request(coactivation_ends), params, verify=False)
    sweep = analysis.sweep(effort, MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, duration,
                                                   coactivation_ends),
                           "p_h", heights, params, verify=False)
    return reference, sweep


def study_criterion(planner, criterion, params=ModelParameters(), coactivation_ends="rest",
                    heights=SWEEP_HEIGHTS, duration=0.4):
    """The Fig. 2 movement and the Fig. 4 sweep planned with ``criterion`` on ``planner`` (a
    planner of that criterion, same grid as the effort's), each warm-started from the effort
    criterion's program of the same movement; returns a :class:`CriterionResult`."""
    if planner.options.criterion != criterion:
        raise ValueError(f"the planner minimises {planner.options.criterion!r}, not {criterion!r}")
    effort_reference, effort_sweep = _effort_programs(planner.intervals, params, coactivation_ends,
                                                      heights, duration)
    scanned, best_c = {}, math.nan
    if criterion == "constant_stiffness":
        found = {}
        for c in CONSTANT_COACTIVATIONS:
            request = MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, REFERENCE.duration, (c, c))
            program = planner.plan(request, params, warm_start=effort_reference)
            scanned[c] = program.cost if program.success else math.inf
            if program.success:
                found[c] = program
        best_c = min(scanned, key=scanned.get)
        reference = found.get(best_c) or program
        sweep_request = MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, duration,
                                        coactivation_ends)
        start = sweep_request.end_coactivations(params)[0]
        sweep = [planner.plan(MovementRequest(sweep_request.p0, sweep_request.pf, h, duration,
                                              coactivation_ends), params, warm_start=warm)
                 for h, warm in zip(heights, effort_sweep) if h >= start]
    else:
        reference = planner.plan(reference_request(coactivation_ends), params,
                                 warm_start=effort_reference)
        sweep = [planner.plan(warm.request, params, warm_start=warm) for warm in effort_sweep]
    return CriterionResult(criterion, reference, sweep, best_c, scanned)


def pulses(program):
    """Runs of N(t) above half its own peak (for the effort criterion, whose N reaches P_h,
    the same as :func:`analysis.pulses`)."""
    return analysis.runs(program.N[:-1] > 0.5 * program.N.max()) if program.N.max() > 0 else 0


@dataclass(frozen=True)
class Feature:
    """One qualitative feature of the paper, asked of a criterion's programs."""

    name: str
    paper: str


FEATURES = (
    Feature("N-shaped β", "the equilibrium trajectory leads, then lags the joint (Fig. 2A)"),
    Feature("three-pulse N", "a three-pulse excitation (Fig. 2F): three runs of N above half "
                             "its peak"),
    Feature("triphasic bursts", "agonist, antagonist, agonist bursts (Fig. 2E)"),
    Feature("velocity asymmetry", "a shorter acceleration than deceleration phase (Fig. 2B)"),
    Feature("stiffness low where β moves fast", "rank correlation of |β̇| and σ at most -0.3 "
                                                 "in Fig. 2 and every Fig. 4 movement (Sect. 5)"),
    Feature("P_h shapes the kinematics", "peak acceleration rises with P_h over Fig. 4's sweep "
                                         "(Fig. 4B)"),
    Feature("scaling with P_h", "the literal scaling error of Fig. 4's sweep against the "
                                "criterion's own Fig. 2 has its least value inside the sweep "
                                "(Fig. 5: a best-scaling P_h exists)"),
)


def features(result):
    """{feature name: (reproduced, the number that says so)} for one criterion."""
    from elbow_motor_program.reproduction.claims import STIFFNESS_CORRELATION, n_shape
    ref, sweep = result.reference, result.sweep
    ok = ref.success and all(p.success for p in sweep)
    if not ref.success:
        return {f.name: (False, "Fig. 2 not planned") for f in FEATURES}
    lead, lag, ordered = n_shape(ref)
    acceleration, deceleration = analysis.phase_durations(ref)
    bursts = analysis.triphasic_bursts(ref)
    rho = [analysis.stiffness_against_beta_rate(p) if np.ptp(p.sigma) > 1e-6 else math.nan
           for p in [ref] + list(sweep)]
    heights = [p.request.p_h for p in sweep]
    peak = [analysis.peak_acceleration(p) for p in sweep]
    order = np.argsort(heights)
    rising = bool(len(sweep) > 1 and np.all(np.diff(np.asarray(peak)[order]) > 1e-6))
    literal = [scaling_error(p, ref, align=False).error for p in sweep]
    best = int(np.argmin(literal)) if literal else 0
    ordered_heights = sorted(heights)
    varies = bool(literal) and np.ptp(literal) > FLAT_ERROR
    interior = varies and ordered_heights[0] < heights[best] < ordered_heights[-1]
    found = {
        "N-shaped β": (lead and lag and ordered,
                       f"β − θ {math.degrees((ref.beta - ref.theta).max()):+.0f}° then "
                       f"{math.degrees((ref.beta - ref.theta).min()):+.0f}°"),
        "three-pulse N": (pulses(ref) == 3, f"{pulses(ref)} pulses"),
        "triphasic bursts": (bursts is not None,
                             "at " + ", ".join(f"{1000 * b:.0f}" for b in bursts) + " ms"
                             if bursts else "none"),
        "velocity asymmetry": (acceleration < deceleration,
                               f"{1000 * acceleration:.0f} / {1000 * deceleration:.0f} ms"),
        "stiffness low where β moves fast": (
            bool(all(np.isfinite(rho)) and max(rho) <= STIFFNESS_CORRELATION),
            "σ constant" if not all(np.isfinite(rho)) else f"ρ ≤ {max(rho):+.2f}"),
        "P_h shapes the kinematics": (rising, f"{min(peak):.0f}-{max(peak):.0f} rad/s²"
                                      if peak else "no sweep"),
        "scaling with P_h": (interior, (f"least E {min(literal):.3f} at P_h = {heights[best]:g}"
                                        if varies else f"E flat over P_h ({min(literal):.3f}-"
                                        f"{max(literal):.3f}): P_h has no effect")
                             if literal else "no sweep"),
    }
    if not ok:
        found = {name: (False, text + "; not every program verified")
                 for name, (_, text) in found.items()}
    return found


def table(results):
    """Markdown lines: one row per criterion, one column per feature."""
    lines = ["| Criterion | J of Fig. 2 | verified | "
             + " | ".join(f.name for f in FEATURES) + " | features |",
             "|---" * (len(FEATURES) + 4) + "|"]
    for result in results:
        found = features(result)
        ref = result.reference
        programs = result.programs
        verified = sum(p.success for p in programs)
        name = NAMES[result.criterion]
        if result.criterion == "constant_stiffness" and math.isfinite(result.constant_coactivation):
            name += (f"; Fig. 2 at the best constant c = {result.constant_coactivation:g} (σ = "
                     f"{ref.sigma[0]:.0f} N·m/rad, rest ends at that c: with c_rest it is "
                     "infeasible)")
        cells = [f"{'yes' if yes else 'no'} ({text})" for yes, text in found.values()]
        lines.append(f"| {name} | {ref.cost:.4g} {UNITS[result.criterion]} | {verified} of "
                     f"{len(programs)} | " + " | ".join(cells)
                     + f" | {sum(yes for yes, _ in found.values())} of {len(FEATURES)} |")
    return lines


def section(results):
    """The report's *Rival criteria* section ([] without the comparison)."""
    rivals = results.criteria
    if not rivals:
        return []
    found = {r.criterion: features(r) for r in rivals}
    scores = {c: sum(yes for yes, _ in f.values()) for c, f in found.items()}
    best = max(scores.values())
    leaders = [c for c, n in scores.items() if n == best]
    effort = scores.get("effort")
    shared = [f.name for f in FEATURES if all(found[c][f.name][0] for c in found)]
    own = [f.name for f in FEATURES if "effort" in found and found["effort"][f.name][0]
           and not any(found[c][f.name][0] for c in found if c != "effort")]
    missing = [f.name for f in FEATURES if "effort" in found and not found["effort"][f.name][0]]
    lines = [
        "## Rival criteria on the same plant",
        "",
        "The abstract concludes that \"the minimal effort criterion best characterizes the "
        "objective of movement planning\". Each criterion below (`SolverOptions.criterion`, "
        "`core/planning/criteria.py`) plans the Fig. 2 movement and Fig. 4's sweep (36° in "
        f"{rivals[0].sweep[0].request.duration:g} s, P_h = "
        f"{', '.join(f'{p.request.p_h:g}' for p in rivals[0].sweep)}) on the same plant, "
        "constraints (9)-(11) and boundary conditions, warm-started from the effort "
        "criterion's programs; every program is re-simulated by the independent integrator "
        "(the verification of the default) and counts only if it passes. The features are "
        "the paper's, asked of each criterion:",
        "",
    ]
    lines += [f"- **{f.name}**: {f.paper}." for f in FEATURES] + [""]
    lines += table(rivals) + [""]
    if effort is not None:
        rivals_best = max(n for c, n in scores.items() if c != "effort") if len(scores) > 1 else 0
        text = (f"The paper's criterion reproduces {effort} of the {len(FEATURES)} features, the "
                f"best rival {rivals_best}"
                + (" (" + ", ".join(NAMES[c] for c, n in scores.items()
                                    if c != "effort" and n == rivals_best) + ")"
                   if len(scores) > 1 else "") + ". ")
        if own:
            text += ("Only the effort criterion gives " + ", ".join(f"*{name}*" for name in own)
                     + ". ")
        if shared:
            text += ("Every criterion gives " + ", ".join(f"*{name}*" for name in shared)
                     + ": on this plant that feature does not tell the criteria apart. ")
        if missing:
            text += ("The effort criterion misses " + ", ".join(f"*{name}*" for name in missing)
                     + " on the literal measure, as in Fig. 5. ")
        text += ("So on this plant \"best characterizes\" holds against these rivals in the "
                 "sense of the most features reproduced" if effort == best and leaders == ["effort"]
                 else "So on this plant \"best characterizes\" is not decided by these features")
        lines += [text + ".", ""]
    return lines
