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

from dataclasses import dataclass
import math
from pathlib import Path
import time

from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.planning.scaling import (REFERENCE, reference_movement, scaled_duration,
                                              scaled_pulse_height)
from elbow_motor_program.reproduction import boundary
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
        ri_gains: Fig. 3, r_f = r_e [1/rad] for the reference movement.
        pulse_heights: Figs. 4-5, P_h for 36 deg in ``slow_duration`` [s].
        durations: Fig. 6, t_f [s] for 36 deg, P_h tuned for scaling.
        amplitudes: Fig. 7, Pf - P0 [rad] at P_h = ``fig7_pulse_height``, t_f tuned.
        near_limit: Fig. 7 again with t_f = ``near_limit`` times each amplitude's feasibility
            limit at P_h = ``fig7_pulse_height`` (where (10) and (11) saturate); 0: skip.
        check_intervals: a finer grid on which the Fig. 5 optimum is recomputed (0: skip).
        variants: the :mod:`.boundary` study's variants.
        robustness: multi-start checks (r = 5, the Figs. 5-6 tunings) and the feasibility limit
            on ``limit_grids``.
        workers: worker processes.
    """

    intervals: int = 100
    ri_gains: tuple = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0)
    pulse_heights: tuple = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)
    slow_duration: float = 0.4
    durations: tuple = (0.22, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
    amplitudes: tuple = tuple(D(a) for a in (24.0, 36.0, 48.0, 60.0, 72.0))
    fig7_pulse_height: float = 0.3
    near_limit: float = 1.02
    check_intervals: int = 200
    variants: tuple = boundary.VARIANTS
    robustness: bool = True
    limit_grids: tuple = (100, 200, 400)
    workers: int = 2


#: The same movements, fewer of them (for the tests).
QUICK = Settings(ri_gains=(0.5, 1.0, 5.0), pulse_heights=(1.0, 0.6, 0.4, 0.3, 0.2),
                 durations=(0.22, 0.3, 0.5), amplitudes=(D(24.0), D(48.0), D(72.0)),
                 check_intervals=0, variants=(), robustness=False)

#: Trend claims the QUICK set cannot decide as the full set does: with 3-5 points instead of
#: 7-9 it misses the steps against the trend that make the full set's verdict "partly".
QUICK_UNDECIDED = {
    ("Fig. 4", "A greater pulse height elicits a higher level of co-contraction."):
        "the full set's non-monotone steps lie between P_h = 0.5 and 0.9",
    ("Fig. 5", "As the pulse height decreases, the rising edge rotates counterclockwise about "
               "the reference's."): "the full set's non-monotone steps lie between the quick heights",
    ("Fig. 6", "As the movement duration increases, the joint stiffness decreases."):
        "the full set's step against the trend is 0.25 -> 0.3 s; the quick set has no 0.25 s",
}

#: Two amplitudes planned independently at the same P_h and t_f (the amplitude-scaling check).
SCALING_PAIR = (D(24.0), D(48.0))
SCALING_PAIR_REQUEST = MovementRequest(REFERENCE.p0, REFERENCE.pf, 0.3, 0.45)


@dataclass
class Results:
    """Everything the figures and the report need.

    Attributes:
        params: the base model parameters of every movement.
        reference: Fig. 2 (the reference movement, verified).
        shortest: the feasibility limit of the Fig. 2 movement at P_h = 1.
        ri_sweep: Fig. 3, one program per RI gain.
        ph_sweep: Figs. 4-5, one program per pulse height.
        fig5: P_h tuned for scaling at ``slow_duration``; fig5_check the same on the finer grid.
        fast_sweep: P_h = 1 at the Fig. 6 durations (the untuned comparison).
        fig6: one ScaledMovement per duration (P_h tuned).
        fig7: one ScaledMovement per amplitude (t_f tuned).
        fig7_limit: one :class:`NearLimit` per amplitude (empty if skipped).
        scaling_pair: the two programs of :data:`SCALING_PAIR`.
        no_viscosity: the reference movement with B = 0 (viscosity_ratio = 0).
        study: one :class:`~.boundary.VariantResult` per ``settings.variants``.
        robustness: a :class:`Robustness`, or None.
        compute_s: wall time of the computation [s]; solves: number of solves.
    """

    settings: Settings
    params: ModelParameters
    reference: object
    shortest: object
    ri_sweep: list
    ph_sweep: list
    fig5: object
    fig5_check: object
    fast_sweep: list
    fig6: list
    fig7: list
    fig7_limit: list
    scaling_pair: list
    no_viscosity: object
    study: list
    robustness: object
    compute_s: float
    solves: int


@dataclass
class NearLimit:
    """A movement planned just above its feasibility limit.

    Attributes:
        limit: the shortest feasible duration [s]; program: the verified program at
            ``margin`` times it.
    """

    limit: float
    program: object


def near_limit(planner, p0, pf, p_h, margin, params=ModelParameters()):
    """The :class:`NearLimit` of P0 -> Pf [rad] at ``p_h``, planned at ``margin`` times the limit."""
    shortest = shortest_duration(planner, p0, pf, p_h, params)
    program = planner.plan(MovementRequest(p0, pf, p_h, margin * shortest.duration), params,
                           warm_start=shortest.program)
    return NearLimit(shortest.duration, program)


def no_viscosity(planner, params=ModelParameters()):
    """The reference movement with B = 0 (the cause of the velocity asymmetry, Sect. 4.1)."""
    return planner.plan(REFERENCE, params.replace(viscosity_ratio=0.0),
                        warm_start=reference_movement(planner, params))


@dataclass
class Robustness:
    """Do the optima depend on where the solver started?

    Attributes:
        r5: {start: program} for the reference at r = 5: cold, warm from r = 1, and at the end
            of the warm-started chain r = 1 -> 2 -> 3 -> 4 -> 5.
        fig5: {start P_h of the scan: tuned P_h} at the Fig. 5 duration.
        fig6: tuned P_h per duration of the Fig. 6 chain run from the longest duration down.
        limits: {intervals: the Fig. 2 feasibility limit [s]}.
    """

    r5: dict
    fig5: dict
    fig6: list
    limits: dict


def r5_starts(planner, params=ModelParameters()):
    """The reference at r = 5 from three starts (see :class:`Robustness`)."""
    target = params.replace(r_f=5.0, r_e=5.0)
    reference = reference_movement(planner, params)
    chain = [reference]
    for gain in (2.0, 3.0, 4.0, 5.0):
        chain.append(planner.plan(REFERENCE, params.replace(r_f=gain, r_e=gain),
                                  warm_start=chain[-1], verify=False))
    return {"cold": planner.plan(REFERENCE, target, verify=False),
            "warm from r = 1": planner.plan(REFERENCE, target, warm_start=reference, verify=False),
            "chain r = 1 -> 5": chain[-1]}


def fig5_starts(planner, duration, starts, params=ModelParameters()):
    """{start: tuned P_h}: the Fig. 5 tuning with its scan started at each P_h of ``starts``."""
    found = {}
    for start in starts:
        seed = planner.plan(MovementRequest(REFERENCE.p0, REFERENCE.pf, start, duration), params,
                            verify=False)
        found[start] = scaled_pulse_height(planner, REFERENCE.p0, REFERENCE.pf, duration, params,
                                           warm_start=seed).program.request.p_h
    return found


#: Scan starts of the Fig. 5 multi-start (the paper's sweep spans 0.2-1).
FIG5_STARTS = (0.2, 0.5, 0.8)


def compute(settings=Settings(), params=ModelParameters()):
    """Plan every movement of Figs. 2-7 with the base ``params`` on ``settings.workers``
    processes, and run the boundary-condition study; returns Results."""
    start = time.perf_counter()
    p0, pf = REFERENCE.p0, REFERENCE.pf
    slow = MovementRequest(p0, pf, 1.0, settings.slow_duration)

    def values(items):
        return [{"value": value} for value in items]

    with ParallelRunner(settings.workers, settings.intervals) as runner:
        # Longest first, so that the two workers finish together.
        study = [runner.submit(boundary.study_variant, variant=v, params=params)
                 for v in settings.variants]
        pending = {
            "fig5_check": settings.check_intervals and runner.submit(
                scaled_pulse_height, intervals=settings.check_intervals, p0=p0, pf=pf,
                duration=settings.slow_duration, params=params),
            # One chain each, so that neighbouring movements follow the same local optimum.
            "fig6": runner.submit_chains(scaled_pulse_height,
                                         [{"duration": t} for t in settings.durations], count=1,
                                         p0=p0, pf=pf, params=params),
            "fig7": runner.submit_chains(scaled_duration,
                                         [{"pf": p0 + a} for a in settings.amplitudes], count=1,
                                         p0=p0, p_h=settings.fig7_pulse_height, params=params),
            "shortest": runner.submit(shortest_duration, p0=p0, pf=pf, p_h=1.0, params=params),
            "fig5": runner.submit(scaled_pulse_height, p0=p0, pf=pf,
                                  duration=settings.slow_duration, params=params),
            "reference": runner.submit(reference_movement, params=params),
            "no_viscosity": runner.submit(no_viscosity, params=params),
            "ri_sweep": runner.submit_chains(plan_varied, values(settings.ri_gains),
                                             request=REFERENCE, name="ri_gain", params=params),
            "ph_sweep": runner.submit_chains(plan_varied, values(settings.pulse_heights),
                                             request=slow, name="p_h", params=params),
            "fast_sweep": runner.submit_chains(plan_varied, values(settings.durations),
                                               request=REFERENCE, name="duration", params=params),
            "scaling_pair": runner.submit_chains(plan_varied, values(SCALING_PAIR),
                                                 request=SCALING_PAIR_REQUEST, name="amplitude",
                                                 params=params),
        }
        limits = [runner.submit(near_limit, p0=p0, pf=p0 + a, p_h=settings.fig7_pulse_height,
                                margin=settings.near_limit, params=params)
                  for a in settings.amplitudes] if settings.near_limit else []
        robust = None
        if settings.robustness:
            robust = {
                "limits": {n: runner.submit(shortest_duration, intervals=n, p0=p0, pf=pf, p_h=1.0,
                                            params=params) for n in settings.limit_grids},
                "r5": runner.submit(r5_starts, params=params),
                "fig5": runner.submit(fig5_starts, duration=settings.slow_duration,
                                      starts=FIG5_STARTS, params=params),
                "fig6": runner.submit_chains(scaled_pulse_height, [
                    {"duration": t} for t in reversed(settings.durations)], count=1,
                    p0=p0, pf=pf, params=params),
            }
        done = {name: work.result() if work else None for name, work in pending.items()}
        done["fig7_limit"] = [work.result() for work in limits]
        done["study"] = [work.result() for work in study]
        if robust:
            done["robustness"] = Robustness(
                r5=robust["r5"].result(), fig5=robust["fig5"].result(),
                fig6=[s.program.request.p_h for s in reversed(robust["fig6"].result())],
                limits={n: work.result().duration for n, work in robust["limits"].items()})
        else:
            done["robustness"] = None
        solves = runner.solves
    return Results(settings=settings, params=params, compute_s=time.perf_counter() - start,
                   solves=solves, **done)


def reproduce(out, settings=Settings(), params=ModelParameters()):
    """Compute (with the base ``params``), draw and report into ``out`` (reproduction.md,
    figures/); returns the Results, the claims and the total wall time [s]."""
    results = compute(settings, params)
    start = time.perf_counter()
    figures = draw_figures(results, Path(out) / "figures")
    figures_s = time.perf_counter() - start
    found = claims(results)
    write_report(results, found, figures, Path(out) / "reproduction.md", figures_s)
    return results, found, results.compute_s + time.perf_counter() - start
