"""``python -m elbow_motor_program.apps.demo --closed-loop``: open vs closed loop on mismatched
plants, the measured table and a figure (planned, open-loop and closed-loop theta(t)).

Runs :func:`elbow_motor_program.core.execution.closed_loop.simulate`: the same closed-loop logic the
``~/execute`` action runs, against the core plant simulator (1 ms RK4) with the plant's model
parameters differing from the planner's, each plan taking :data:`LATENCY` of plant time.
Deterministic; no ROS processes (the action itself is exercised in tests/test_execute_action.py).
"""

import json
import math

import numpy as np

from elbow_motor_program.core.execution.closed_loop import Goal, simulate
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.service import planner_for
from elbow_motor_program.plotting import subplots

P0, PF, DURATION = math.radians(80.0), math.radians(116.0), 0.25
LATENCY = 0.04  # s of plant time per plan (about a cold IPOPT solve here)
#: Errors are read this long after the first program's planned end [s].
READ_AT = 3.0
NOMINAL = ModelParameters()
#: case -> (plant parameters, push (torque N*m, delay after the program's t = 0 s, duration s))
CASES = {
    "flexor 30 % weaker": (NOMINAL.replace(kappa_f=0.7 * NOMINAL.kappa_f), None),
    "inertia +50 %": (NOMINAL.replace(inertia=1.5 * NOMINAL.inertia), None),
    "push 2 N*m, 100 ms, mid-movement": (NOMINAL, (2.0, 0.125, 0.1)),
    "push 2 N*m from mid-movement on (sustained)": (NOMINAL, (2.0, 0.125, 30.0)),
}


def run_cases(cases=CASES):
    """{case: {"open": run, "closed": run}} with each run's error at READ_AT and replans."""
    planner = planner_for()
    rows = {}
    for name, (plant, push) in cases.items():
        rows[name] = {}
        for mode, replan in (("open", False), ("closed", True)):
            run = simulate(Goal(PF, 1.0, DURATION, replan), NOMINAL, plant, planner, theta0=P0,
                           push=push, latency=LATENCY, extra_time=READ_AT + 1.0)
            at = run["start"] + DURATION + READ_AT
            run["error_deg"] = math.degrees(abs(np.interp(at, run["t"], run["theta"]) - PF))
            run["end_error_deg"] = math.degrees(abs(np.interp(run["start"] + DURATION, run["t"],
                                                              run["theta"]) - PF))
            rows[name][mode] = run
    return rows


def figure(rows, path):
    fig, axes = subplots(len(rows), 1, figsize=(8, 2.6 * len(rows)), sharex=True)
    for axis, (name, runs) in zip(np.atleast_1d(axes), rows.items()):
        program = runs["closed"]["program"]
        axis.plot(program.t, np.degrees(program.theta), "k--", label="planned")
        for mode, style in (("open", "tab:red"), ("closed", "tab:blue")):
            run = runs[mode]
            axis.plot(run["t"] - run["start"], np.degrees(run["theta"]), color=style,
                      label=f"{mode} loop ({run['outcome'].replans} replans)")
        axis.axhline(math.degrees(PF), color="grey", lw=0.5)
        axis.set_title(name)
        axis.set_ylabel("theta [deg]")
        axis.set_xlim(-0.05, DURATION + READ_AT)
        axis.legend(loc="lower right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t from the program's start [s]")
    fig.savefig(path, dpi=110)


def main(out):
    rows = run_cases()
    summary = {}
    print(f"closed loop vs open loop, 80 -> 116 deg in {DURATION} s, error {READ_AT:g} s after the "
          "planned end (and at the planned end):")
    print(f"{'case':46s} {'open loop':>18s} {'closed loop':>18s} {'replans':>8s}")
    for name, runs in rows.items():
        open_run, closed = runs["open"], runs["closed"]
        print(f"{name:46s} {open_run['error_deg']:7.2f} ({open_run['end_error_deg']:5.2f}) deg "
              f"{closed['error_deg']:7.3f} ({closed['end_error_deg']:5.2f}) deg "
              f"{closed['outcome'].replans:8d}")
        summary[name] = {"open_loop_error_deg": open_run["error_deg"],
                         "closed_loop_error_deg": closed["error_deg"],
                         "open_loop_error_at_end_deg": open_run["end_error_deg"],
                         "closed_loop_error_at_end_deg": closed["end_error_deg"],
                         "replans": closed["outcome"].replans,
                         "closed_loop_result": closed["outcome"].message}
    figure(rows, out / "closed_loop.png")
    (out / "closed_loop.json").write_text(json.dumps(summary, indent=2))
    print(f"figure: {out / 'closed_loop.png'}; summary: {out / 'closed_loop.json'}")
    return 0
