"""The closed loop of ``~/execute`` across the issue's matrix, in the core simulation (the same
loop code the action runs, the plant on its simulated clock: the numbers do not depend on the
machine's load): flexion and extension of 20, 40 and 60 deg on plants that differ from the
planner's model, and slow movements on the nominal plant, each open loop (the reference, the
same goal without replans) and closed loop (``replan``).

Per case: the final error 1 s after the planned end, the overshoot past Pf, the RMS deviation
from the first plan over the movement, the settling time into 0.5 deg of Pf after the planned
end, theta's peak-to-peak in the hold (0.5-1.5 s after the end), the replans, and the ratio of
closed to open loop's final error. Prints a Markdown table (the README's).

    python benchmarks/bench_closed_loop.py [--quick]
"""

import argparse
from dataclasses import replace
import math
import sys
import time

import numpy as np

from elbow_motor_program.core.execution.closed_loop import ClosedLoopSettings, Goal
from elbow_motor_program.core.execution.loop_simulation import mismatched_plants, simulate
from elbow_motor_program.core.model.parameters import ModelParameters

D = math.radians
NOMINAL = ModelParameters()
#: The issue's targets.
FINAL = 0.5
OVERSHOOT = 2.0
HOLD_P2P = 0.3
PLANTS = mismatched_plants(NOMINAL)
#: (amplitude [deg], duration [s]) of the fast movements; flexions start at 70 deg,
#: extensions at 110 deg.
FAST = ((20.0, 0.25), (40.0, 0.4), (60.0, 0.6))
SLOW = ((40.0, 0.8), (40.0, 1.2), (40.0, 2.0))


def movements(quick=False):
    """(label, p0, pf, duration) of the matrix's movements."""
    for amplitude, duration in (FAST[:1] if quick else FAST):
        yield f"flexion {amplitude:g} deg in {duration:g} s", 70.0, 70.0 + amplitude, duration
        yield f"extension {amplitude:g} deg in {duration:g} s", 110.0, 110.0 - amplitude, duration


def judge(run, p0, pf):
    """(final error, overshoot, RMS from the plan, settling time, hold p2p) in deg and s."""
    program = run.program
    end = run.start + program.request.duration
    sign = 1.0 if pf > p0 else -1.0
    overshoot = max(0.0, float(np.max(sign * (run.theta - D(pf)))))
    planned = np.interp(run.t, run.start + program.t, program.theta)
    moving = (run.t >= run.start) & (run.t <= end)
    rms = float(np.sqrt(np.mean((run.theta[moving] - planned[moving]) ** 2)))
    outside = np.flatnonzero((run.t >= end) & (np.abs(run.theta - D(pf)) > D(FINAL)))
    settling = 0.0 if outside.size == 0 else float(run.t[outside[-1]] - end)
    _, hold = run.window(end + 0.5, end + 1.5)
    return (math.degrees(abs(run.theta_at(end + 1.0) - D(pf))), math.degrees(overshoot),
            math.degrees(rms), settling, math.degrees(float(np.ptp(hold))))


def case(plant, push, p0, pf, duration, replan, settings=ClosedLoopSettings()):
    # long enough for every goal to end (ClosedLoopSettings.max_hold_time after the end)
    run = simulate(Goal(D(pf), 1.0, duration, replan), NOMINAL, plant, settings=settings,
                   theta0=D(p0), push=push, extra_time=3.5)
    status = run.outcome.status if run.outcome is not None else "none"
    replans = getattr(run.outcome, "replans", 0) if run.outcome is not None else 0
    return (status, replans, *judge(run, p0, pf))


def with_setting(settings, name, value):
    """``settings`` with field ``name`` (``hold.<field>`` for the hold's gains) set to
    ``value``."""
    if name.startswith("hold."):
        return replace(settings, hold=with_setting(settings.hold, name[5:], value))
    kind = type(getattr(settings, name))
    return replace(settings, **{name: value == "true" if kind is bool else kind(value)})


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="the 20 deg movements only (a smoke run)")
    parser.add_argument("--setting", action="append", default=[], metavar="NAME=VALUE",
                        help="a ClosedLoopSettings field for the closed loop (hold.<field> for its "
                        "HoldGains; to compare variants)")
    args = parser.parse_args(argv)
    settings = ClosedLoopSettings()
    for item in args.setting:
        settings = with_setting(settings, *item.split("=", 1))
    rows = [(label, name, p0, pf, duration) for label, p0, pf, duration in movements(args.quick)
            for name in PLANTS]
    rows += [(label, "nominal", p0, pf, duration) for amplitude, duration in
             (SLOW[:1] if args.quick else SLOW)
             for label, p0, pf in ((f"slow flexion {amplitude:g} deg in {duration:g} s", 70.0,
                                    70.0 + amplitude),
                                   (f"slow extension {amplitude:g} deg in {duration:g} s", 110.0,
                                    110.0 - amplitude))]
    print("| movement | plant | open loop: final (deg) | RMS (deg) | overshoot (deg) | "
          "closed loop: final (deg) | RMS (deg) | overshoot (deg) | settling (s) | hold p2p (deg) "
          "| replans | final closed/open | outcome | targets |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    begin, misses = time.perf_counter(), 0
    for label, name, p0, pf, duration in rows:
        plant, push = PLANTS[name]
        _, _, open_final, open_overshoot, open_rms, _, _ = case(plant, push, p0, pf, duration,
                                                                False)
        status, replans, final, overshoot, rms, settling, p2p = case(plant, push, p0, pf,
                                                                     duration, True, settings)
        met = [final <= FINAL, overshoot <= OVERSHOOT, p2p <= HOLD_P2P, status == "succeeded"]
        misses += not all(met)
        verdict = "met" if all(met) else "missed: " + ", ".join(
            what for what, ok in zip(("final", "overshoot", "hold", "outcome"), met) if not ok)
        # the ratio where open loop misses at all (nominal plants: both about 0)
        ratio = f"{final / open_final:.3f}" if open_final >= 0.05 else "-"
        print(f"| {label} | {name} | {open_final:.2f} | {open_rms:.2f} | {open_overshoot:.2f} | "
              f"{final:.2f} | {rms:.2f} | {overshoot:.2f} | {settling:.2f} | {p2p:.2f} | "
              f"{replans} | {ratio} | {status} | {verdict} |", flush=True)
    print(f"\n{len(rows)} cases, {misses} missing a target (final <= {FINAL:g} deg, overshoot <= "
          f"{OVERSHOOT:g} deg, hold p2p <= {HOLD_P2P:g} deg, succeeded); "
          f"{time.perf_counter() - begin:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
