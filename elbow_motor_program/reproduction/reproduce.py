"""``elbow-motor-program reproduce`` (``make reproduce``): the paper's Figs. 2-7 and its claims.

Every movement of Sects. 4.1-4.4 is planned on worker processes (both cores, warm-started chains,
:class:`~elbow_motor_program.reproduction.analysis.ParallelRunner`), the figures are drawn in the paper's
panel layouts, and a markdown report states each claim of the paper, our numbers and a verdict.
SI units inside; degrees only in labels and text.

The computation is cut into modules: this one (what is computed: :class:`Settings`,
:func:`compute`, :class:`Results`), :mod:`.boundary` (the boundary-condition study),
:mod:`.claims` (the paper's claims and their verdicts), :mod:`.figures` and :mod:`.report`. The
tests check the same :func:`compute` and :func:`~.claims.claims` that write the report.
"""

from dataclasses import dataclass, replace
import math
from pathlib import Path
import time

from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.planning.scaling import (REFERENCE, reference_movement,
                                                       reference_request, scaled_duration,
                                                       scaled_pulse_height)
from elbow_motor_program.reproduction import boundary
from elbow_motor_program.reproduction import criteria as criteria_module
from elbow_motor_program.reproduction.analysis import ParallelRunner, plan_varied, shortest_duration
from elbow_motor_program.reproduction.claims import (CONFIRMED, NOT_CONFIRMED, PARTLY,  # noqa: F401
                                                     claims)
from elbow_motor_program.reproduction.figures import draw_figures
from elbow_motor_program.reproduction.report import (TIME_TARGET_S, verification_summary,  # noqa: F401
                                                     write_report)

D = math.radians


@dataclass(frozen=True)
class Settings:
    """The movement sets to compute (SI units); the defaults are the paper's figures.

    Attributes:
        intervals: transcription intervals of every solve.
        coactivation_ends: the boundary co-activation of every movement
            (:class:`~elbow_motor_program.core.planning.request.MovementRequest`).
        ri_gains: Fig. 3, r_f = r_e [1/rad] for the reference movement.
        pulse_heights: Figs. 4-5, P_h for 36 deg in ``slow_duration`` [s].
        durations: Fig. 6, t_f [s] for 36 deg, P_h tuned for scaling.
        amplitudes: Fig. 7, Pf - P0 [rad] at P_h = ``fig7_pulse_height``, t_f tuned.
        near_limit: Fig. 7 again with t_f = ``near_limit`` times each amplitude's feasibility
            limit at P_h = ``fig7_pulse_height`` (where (10) and (11) saturate); 0: skip.
        viscosity_heights: P_h of the ``slow_duration`` movements re-planned with B = 0 (besides
            the reference) for the claims on joint viscosity.
        check_intervals: a finer grid on which the Fig. 5 optimum is recomputed (0: skip).
        variants: the :mod:`.boundary` study's variants.
        ends_grid: the :mod:`.boundary` study of the start and end co-activation apart:
            (c(0), c(t_f)) pairs, c(0) None for a free start (empty: skip).
        criteria: the rival criteria compared on the same plant (:mod:`.criteria`; empty: skip).
        compare_ends: boundary choices under which every claim is graded again (the preset's
            evidence; empty: skip).
        robustness: multi-start checks (r = 5, the Figs. 5-6 tunings) and the feasibility limit
            on ``limit_grids``.
        workers: worker processes (0: in this process).
    """

    intervals: int = 100
    coactivation_ends: object = "rest"
    ri_gains: tuple = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0)
    pulse_heights: tuple = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)
    slow_duration: float = 0.4
    durations: tuple = (0.22, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
    amplitudes: tuple = tuple(D(a) for a in (24.0, 36.0, 48.0, 60.0, 72.0))
    fig7_pulse_height: float = 0.3
    near_limit: float = 1.02
    viscosity_heights: tuple = (1.0, 0.3)
    check_intervals: int = 200
    variants: tuple = boundary.VARIANTS
    ends_grid: tuple = boundary.ENDS_GRID
    criteria: tuple = criteria_module.RIVALS
    compare_ends: tuple = ("relaxed_start",)
    robustness: bool = True
    limit_grids: tuple = (100, 200, 400)
    workers: int = 2


#: The same movements, fewer of them (for the tests).
QUICK = Settings(ri_gains=(0.5, 1.0, 5.0), pulse_heights=(1.0, 0.6, 0.4, 0.3, 0.2),
                 durations=(0.22, 0.3, 0.5), amplitudes=(D(24.0), D(48.0), D(72.0)),
                 check_intervals=0, variants=(), ends_grid=(), criteria=(), compare_ends=(),
                 robustness=False)

#: Trend claims the QUICK set cannot decide as the full set does: with 3-5 points instead of
#: 7-9 it misses the steps against the trend that make the full set's verdict "partly".
QUICK_UNDECIDED = {
    ("Fig. 4", "A greater pulse height elicits a higher level of co-contraction."):
        "the full set's non-monotone steps lie between P_h = 0.5 and 0.9",
}

#: Two amplitudes planned independently at the same P_h and t_f (the amplitude-scaling check).
SCALING_PAIR = (D(24.0), D(48.0))
SCALING_PAIR_REQUEST = MovementRequest(REFERENCE.p0, REFERENCE.pf, 0.3, 0.45)


@dataclass
class Results:
    """Everything the figures and the report need.

    The velocity-scaled families come twice: tuned on the literal eqs. (16)-(17) (``fig5``,
    ``fig6``, ``fig7``: what the paper's claims are graded on) and on the project's time-shifted
    measure (``*_shifted``: the extension reported beside them).

    Attributes:
        params: the base model parameters of every movement.
        reference: Fig. 2 (the reference movement, verified).
        shortest: the feasibility limit of the Fig. 2 movement at P_h = 1.
        ri_sweep: Fig. 3, one program per RI gain.
        ph_sweep: Figs. 4-5, one program per pulse height.
        fig5, fig5_shifted: P_h tuned for scaling at ``slow_duration``; fig5_check the literal
            tuning on the finer grid.
        fast_sweep: P_h = 1 at the Fig. 6 durations (the untuned comparison).
        fig6, fig6_shifted: one ScaledMovement per duration (P_h tuned).
        fig7, fig7_shifted: one ScaledMovement per amplitude (t_f tuned).
        fig7_limit: one :class:`NearLimit` per amplitude (empty if skipped).
        scaling_pair: the two programs of :data:`SCALING_PAIR`.
        viscosity: [(program, the same with B = 0)] for the reference and the
            ``viscosity_heights`` movements.
        study: one :class:`~.boundary.VariantResult` per ``settings.variants``.
        ends_study: one :class:`~.boundary.EndsResult` per ``settings.ends_grid`` pair.
        criteria: one :class:`~.criteria.CriterionResult` per ``settings.criteria``.
        robustness: a :class:`Robustness`, or None.
        comparisons: {boundary choice: Results of the figures' movements with it} for
            ``settings.compare_ends``.
        compute_s: wall time of the computation [s]; solves: number of solves.
    """

    settings: Settings
    params: ModelParameters
    reference: object
    shortest: object
    ri_sweep: list
    ph_sweep: list
    fig5: object
    fig5_shifted: object
    fig5_check: object
    fast_sweep: list
    fig6: list
    fig6_shifted: list
    fig7: list
    fig7_shifted: list
    fig7_limit: list
    scaling_pair: list
    viscosity: list
    study: list
    ends_study: list
    criteria: list
    robustness: object
    comparisons: dict
    compute_s: float
    solves: int

    @property
    def no_viscosity(self):
        """The reference movement with B = 0."""
        return self.viscosity[0][1]


@dataclass
class NearLimit:
    """A movement planned just above its feasibility limit.

    Attributes:
        limit: the shortest feasible duration [s]; program: the verified program at
            ``margin`` times it.
    """

    limit: float
    program: object


def near_limit(planner, p0, pf, p_h, margin, params=ModelParameters(), coactivation_ends="rest"):
    """The :class:`NearLimit` of P0 -> Pf [rad] at ``p_h``, planned at ``margin`` times the limit."""
    shortest = shortest_duration(planner, p0, pf, p_h, params, coactivation_ends=coactivation_ends)
    program = planner.plan(MovementRequest(p0, pf, p_h, margin * shortest.duration,
                                           coactivation_ends), params, warm_start=shortest.program)
    return NearLimit(shortest.duration, program)


def with_and_without_viscosity(planner, requests, params=ModelParameters()):
    """[(program, the same movement with B = 0)] for each request (the cause of the velocity
    asymmetry and the torque imbalance, Sects. 4.1 and 5)."""
    pairs = []
    for request in requests:
        program = planner.plan(request, params)
        pairs.append((program, planner.plan(request, params.replace(viscosity_ratio=0.0),
                                            warm_start=program)))
    return pairs


@dataclass
class Robustness:
    """Do the optima depend on where the solver started?

    Attributes:
        r5: {start: program} for the reference at r = 5: cold, warm from r = 1, and at the end
            of the warm-started chain r = 1 -> 2 -> 3 -> 4 -> 5.
        fig5: {start P_h of the scan: tuned P_h} at the Fig. 5 duration (literal measure).
        fig6: tuned P_h per duration of the Fig. 6 chain run from the longest duration down.
        limits: {intervals: the Fig. 2 feasibility limit [s]}.
    """

    r5: dict
    fig5: dict
    fig6: list
    limits: dict


def r5_starts(planner, params=ModelParameters(), coactivation_ends="rest"):
    """The reference at r = 5 from three starts (see :class:`Robustness`)."""
    target = params.replace(r_f=5.0, r_e=5.0)
    request = reference_request(coactivation_ends)
    reference = reference_movement(planner, params, coactivation_ends)
    chain = [reference]
    for gain in (2.0, 3.0, 4.0, 5.0):
        chain.append(planner.plan(request, params.replace(r_f=gain, r_e=gain),
                                  warm_start=chain[-1], verify=False))
    return {"cold": planner.plan(request, target, verify=False),
            "warm from r = 1": planner.plan(request, target, warm_start=reference, verify=False),
            "chain r = 1 -> 5": chain[-1]}


def fig5_starts(planner, duration, starts, params=ModelParameters(), coactivation_ends="rest"):
    """{start: tuned P_h}: the (literal) Fig. 5 tuning with its scan started at each P_h of
    ``starts``."""
    found = {}
    for start in starts:
        seed = planner.plan(MovementRequest(REFERENCE.p0, REFERENCE.pf, start, duration,
                                            coactivation_ends), params, verify=False)
        found[start] = scaled_pulse_height(planner, REFERENCE.p0, REFERENCE.pf, duration, params,
                                           warm_start=seed, coactivation_ends=coactivation_ends,
                                           align=False).program.request.p_h
    return found


#: Scan starts of the Fig. 5 multi-start (the paper's sweep spans 0.2-1).
FIG5_STARTS = (0.2, 0.5, 0.8)


def compute(settings=Settings(), params=ModelParameters(), runner=None):
    """Plan every movement of Figs. 2-7 with the base ``params`` on ``settings.workers``
    processes (or on ``runner``, a :class:`ParallelRunner`), and run the boundary-condition
    studies and the rival criteria; returns Results (with ``settings.compare_ends``, each
    comparison's Results in ``comparisons``)."""
    start = time.perf_counter()
    own = runner is None
    runner = runner or ParallelRunner(settings.workers, settings.intervals)
    try:
        collect = _submit(settings, params, runner)
        others = {ends: _submit(comparison_settings(settings, ends), params, runner)
                  for ends in settings.compare_ends}
        done = collect()
        done["comparisons"] = {ends: Results(**other(), comparisons={}, compute_s=math.nan,
                                             solves=0) for ends, other in others.items()}
        solves = runner.solves
    finally:
        if own:
            runner.close()
    return Results(**done, compute_s=time.perf_counter() - start, solves=solves)


def comparison_settings(settings, ends):
    """``settings`` for re-grading the claims with the boundary choice ``ends``: the figures'
    movements only (no studies, no robustness, no finer grid)."""
    return replace(settings, coactivation_ends=ends, variants=(), ends_grid=(), criteria=(),
                   robustness=False, check_intervals=0, compare_ends=())


def _submit(settings, params, runner):
    """Submit every movement of ``settings`` to ``runner``; returns a function that collects
    them into Results' fields (all but compute_s, solves and comparisons)."""
    p0, pf = REFERENCE.p0, REFERENCE.pf
    ends = settings.coactivation_ends
    slow = MovementRequest(p0, pf, 1.0, settings.slow_duration, ends)
    reference = reference_request(ends)

    def values(items):
        return [{"value": value} for value in items]

    # Longest first, so that the two workers finish together.
    study = [runner.submit(boundary.study_variant, variant=v, params=params)
             for v in settings.variants]
    ends_study = [runner.submit(boundary.study_ends, ends=pair, params=params)
                  for pair in settings.ends_grid]
    rivals = [runner.submit(criteria_module.study_criterion,
                            options=criteria_module.options_for(name), criterion=name,
                            params=params, coactivation_ends=ends,
                            heights=settings.pulse_heights, duration=settings.slow_duration)
              for name in settings.criteria]
    # The near-limit family next: its infeasible trials are the slowest solves.
    limits = [runner.submit(near_limit, p0=p0, pf=p0 + a, p_h=settings.fig7_pulse_height,
                            margin=settings.near_limit, params=params, coactivation_ends=ends)
              for a in reversed(settings.amplitudes)][::-1] if settings.near_limit else []
    tuned = {}
    for align, suffix in ((False, ""), (True, "_shifted")):
        common = {"p0": p0, "pf": pf, "params": params, "coactivation_ends": ends,
                  "align": align}
        # One chain each, so that neighbouring movements follow the same local optimum.
        tuned["fig6" + suffix] = runner.submit_chains(
            scaled_pulse_height, [{"duration": t} for t in settings.durations], count=1,
            **common)
        tuned["fig7" + suffix] = runner.submit_chains(
            scaled_duration, [{"pf": p0 + a} for a in settings.amplitudes], count=1,
            p_h=settings.fig7_pulse_height, **{k: v for k, v in common.items() if k != "pf"})
        tuned["fig5" + suffix] = runner.submit(
            scaled_pulse_height, duration=settings.slow_duration, **common)
    pending = {
        "fig5_check": settings.check_intervals and runner.submit(
            scaled_pulse_height, intervals=settings.check_intervals, p0=p0, pf=pf,
            duration=settings.slow_duration, params=params, coactivation_ends=ends,
            align=False),
        **tuned,
        "shortest": runner.submit(shortest_duration, p0=p0, pf=pf, p_h=1.0, params=params,
                                  coactivation_ends=ends),
        "reference": runner.submit(reference_movement, params=params, coactivation_ends=ends),
        "viscosity": runner.submit(with_and_without_viscosity, requests=[reference] + [
            MovementRequest(p0, pf, h, settings.slow_duration, ends)
            for h in settings.viscosity_heights], params=params),
        "ri_sweep": runner.submit_chains(plan_varied, values(settings.ri_gains),
                                         request=reference, name="ri_gain", params=params),
        "ph_sweep": runner.submit_chains(plan_varied, values(settings.pulse_heights),
                                         request=slow, name="p_h", params=params),
        "fast_sweep": runner.submit_chains(plan_varied, values(settings.durations),
                                           request=reference, name="duration", params=params),
        "scaling_pair": runner.submit_chains(
            plan_varied, values(SCALING_PAIR), request=MovementRequest(
                SCALING_PAIR_REQUEST.p0, SCALING_PAIR_REQUEST.pf, SCALING_PAIR_REQUEST.p_h,
                SCALING_PAIR_REQUEST.duration, ends), name="amplitude", params=params),
    }
    robust = None
    if settings.robustness:
        robust = {
            "limits": {n: runner.submit(shortest_duration, intervals=n, p0=p0, pf=pf, p_h=1.0,
                                        params=params, coactivation_ends=ends)
                       for n in settings.limit_grids},
            "r5": runner.submit(r5_starts, params=params, coactivation_ends=ends),
            "fig5": runner.submit(fig5_starts, duration=settings.slow_duration,
                                  starts=FIG5_STARTS, params=params, coactivation_ends=ends),
            "fig6": runner.submit_chains(scaled_pulse_height, [
                {"duration": t} for t in reversed(settings.durations)], count=1,
                p0=p0, pf=pf, params=params, coactivation_ends=ends, align=False),
        }

    def collect():
        done = {name: work.result() if work else None for name, work in pending.items()}
        done["fig7_limit"] = [work.result() for work in limits]
        done["study"] = [work.result() for work in study]
        done["ends_study"] = [work.result() for work in ends_study]
        done["criteria"] = [work.result() for work in rivals]
        done["robustness"] = None
        if robust:
            done["robustness"] = Robustness(
                r5=robust["r5"].result(), fig5=robust["fig5"].result(),
                fig6=[s.program.request.p_h for s in reversed(robust["fig6"].result())],
                limits={n: work.result().duration for n, work in robust["limits"].items()})
        return dict(done, settings=settings, params=params)
    return collect


def reproduce(out, settings=Settings(), params=ModelParameters(), monte_carlo=None):
    """Compute (with the base ``params``), draw and report into ``out`` (reproduction.md,
    figures/); ``monte_carlo``: a stored Monte Carlo run (:mod:`.monte_carlo`) to report.
    Returns the Results, the claims and the total wall time [s]."""
    results = compute(settings, params)
    start = time.perf_counter()
    figures = draw_figures(results, Path(out) / "figures")
    figures_s = time.perf_counter() - start
    found = claims(results)
    write_report(results, found, figures, Path(out) / "reproduction.md", figures_s, monte_carlo)
    return results, found, results.compute_s + time.perf_counter() - start
