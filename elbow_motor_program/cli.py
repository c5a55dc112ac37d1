"""The ``elbow-motor-program`` command line. Degrees appear only here, and are labelled."""

import argparse
import json
import math
from pathlib import Path
import sys

from . import bag_commands, replay, reproduce
from .analysis import scaled_duration
from .errors import ElbowMotorProgramError
from .parameters import ModelParameters
from .planner import MotorProgramPlanner, MovementRequest

FIG2 = {"p0_deg": 80.0, "pf_deg": 116.0, "p_h": 1.0, "duration": 0.25}


def _add_plan(subparsers):
    plan = subparsers.add_parser(
        "plan", help="plan one movement; writes program.json and program.png",
        description="Plan a minimal-effort movement (defaults: the paper's Fig. 2 movement).")
    plan.add_argument("--p0", type=float, default=FIG2["p0_deg"],
                      help="initial joint angle P0 in DEGREES (0 = full extension; default 80)")
    plan.add_argument("--pf", type=float, default=FIG2["pf_deg"],
                      help="final joint angle Pf in DEGREES (default 116)")
    plan.add_argument("--ph", type=float, default=FIG2["p_h"],
                      help="pulse height P_h, upper bound of N(t), in (0, 1] (default 1)")
    plan.add_argument("--duration", type=_duration, default=FIG2["duration"],
                      help="movement window t_f in SECONDS, or 'auto': chosen by velocity scaling "
                           "against the Fig. 2 movement (Sect. 4.4; default 0.25)")
    plan.add_argument("--intervals", type=int, default=100,
                      help="transcription intervals (default 100)")
    plan.add_argument("--ri-gain", type=float, default=None,
                      help="reciprocal-inhibition gain r_f = r_e in 1/rad (default 1.0)")
    plan.add_argument("--out", type=Path, default=Path("motor_program_out"),
                      help="output folder (default ./motor_program_out)")
    plan.add_argument("--no-plot", action="store_true", help="skip program.png")
    plan.set_defaults(run=_run_plan)


def _duration(text):
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds nor 'auto': {text!r}") from None


def _run_plan(args):
    params = ModelParameters()
    if args.ri_gain is not None:
        params = params.replace(r_f=args.ri_gain, r_e=args.ri_gain)
    planner = MotorProgramPlanner(args.intervals)
    p0, pf = math.radians(args.p0), math.radians(args.pf)
    if args.duration == "auto":
        scaled = scaled_duration(planner, p0, pf, args.ph, params)
        program = scaled.program
        print(f"duration {program.request.duration:.3f} s chosen by velocity scaling: scaling "
              f"error {scaled.fit.error:.4f} after {scaled.solves} solves")
    else:
        program = planner.plan(MovementRequest(p0, pf, args.ph, args.duration), params)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "program.json").write_text(json.dumps(program.to_dict(), indent=1))
    written = [args.out / "program.json"]
    if not args.no_plot:
        from .plotting import program_figure, save
        save(program_figure(program), args.out / "program.png")
        written.append(args.out / "program.png")
    print(program.message)
    verification = program.verification
    print(f"re-simulation ({verification.method}): final error {verification.final_error_deg:.2e} deg,"
          f" largest deviation {verification.max_deviation_deg:.2e} deg")
    for sentence in program.solver.active_bounds:
        print(f"  active: {sentence}")
    print("wrote " + ", ".join(str(path) for path in written))
    return 0 if program.success else 1


def build_parser():
    parser = argparse.ArgumentParser(
        prog="elbow-motor-program",
        description="Minimal-effort motor programs for the elbow (angles in degrees at this CLI).")
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_plan(subparsers)
    reproduce.add_parser(subparsers)
    replay.add_parser(subparsers)
    bag_commands.add_parser(subparsers)
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ElbowMotorProgramError as error:
        print(f"elbow-motor-program {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
