"""The ``elbow-motor-program`` command line: every subcommand's arguments and printing.

Degrees appear only here, and are labelled; everything below this module works in SI units.
"""

import argparse
import json
import math
from pathlib import Path
import sys

from elbow_motor_program.core.errors import ElbowMotorProgramError, LogError
from elbow_motor_program.core.names import UNITS
from elbow_motor_program.core.parameters import ModelParameters
from elbow_motor_program.core.planner import MotorProgramPlanner, MovementRequest
from elbow_motor_program.core.scaling import scaled_duration
from elbow_motor_program.recording.bag import reindex
from elbow_motor_program.recording.export import export_csv, export_plot
from elbow_motor_program.recording.replay import replay_offline
from elbow_motor_program.reproduction import reproduce as reproduction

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
        from elbow_motor_program.plotting import program_figure, save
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


def _run_replay(args):
    if not args.offline:
        from elbow_motor_program.ros.bag_player_node import main as play
        return play(args.bag, rate=args.rate, topics=args.topics, loop=args.loop,
                    delay=args.delay, wait_for=args.wait_for or ())
    report = replay_offline(args.bag)
    inputs = ", ".join(f"{kind} {count}" for kind, count in report.inputs.items())
    rejected = ", ".join(f"{kind} {count}" for kind, count in report.rejected.items())
    if rejected:
        inputs += f"; rejected by the plant: {rejected}"
    print(f"offline replay of {args.bag}: inputs ({inputs}), {report.samples} joint states "
          f"compared; plant parameters: {report.parameters_source}")
    for number, program in enumerate(report.programs, 1):
        print(f"  program {number} received at {program.received:.3f} s: started "
              f"{1000 * program.start_offset:+.1f} ms from its reception, {program.samples} "
              f"samples, largest |d theta| = {program.max_theta_error:.2e} rad")
    print("largest |recorded - re-executed|: " + ", ".join(
        f"{name} {value:.2e} {UNITS.get(name.split('.')[-1], '')}".rstrip()
        for name, value in report.max_errors.items()))
    print(f"  (theta: {math.degrees(report.max_theta_error):.2e} deg)")
    if report.first_unmatched is not None:
        kind, received = report.first_unmatched
        print(f"  the {kind} received at {received:.3f} s is the first input that no step "
              f"reproduces: the run differs from there on")
    ok = report.max_theta_error <= args.tolerance
    print("matches the recording" if ok else
          f"DIFFERS from the recording by more than {args.tolerance:g} rad")
    return 0 if ok else 1

def _add_replay(subparsers):
    parser = subparsers.add_parser(
        "replay", help="republish a bag on ROS topics, or re-execute it offline",
        description="Republish a recorded run with its original timing (like ros2 bag play), "
                    "or with --offline re-execute its programs in the plant simulator without "
                    "ROS and compare with the recorded joint states.")
    parser.add_argument("bag", help="bag folder (or its .mcap file)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="playback speed factor (default 1: real time)")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics")
    parser.add_argument("--loop", action="store_true", help="replay again and again")
    parser.add_argument("--wait-for", nargs="+", metavar="TOPIC",
                        help="start once these topics have subscribers (e.g. the controller's "
                             "/joint_states): discovery can take seconds")
    parser.add_argument("--delay", type=float, default=0.5,
                        help="seconds to wait before playing, after --wait-for (default 0.5)")
    parser.add_argument("--offline", action="store_true",
                        help="re-execute in the plant simulator instead (no ROS)")
    parser.add_argument("--tolerance", type=float, default=1e-6,
                        help="--offline: largest accepted |theta difference| in rad "
                             "(default 1e-6); exit status 1 beyond it")
    parser.set_defaults(run=_run_replay)


def _run_reindex(args):
    report = reindex(args.bag)
    if report.was_complete:
        print(f"{report.mcap_path} was complete; metadata.yaml rewritten "
              f"({report.messages} messages in {report.chunks} chunks)")
    else:
        print(f"recovered {report.mcap_path}: {report.messages} messages in {report.chunks} "
              f"chunks, dropped {report.dropped_bytes} bytes of incomplete tail; summary, footer "
              f"and metadata.yaml written")
    return 0

def _run_export(args):
    if args.csv is None and args.plot is None:
        raise LogError("nothing to export: give --csv DIR and/or --plot FILE")
    if args.csv is not None:
        written = export_csv(args.bag, args.csv)
        print(f"wrote {len(written)} topic files to {args.csv}")
    if args.plot is not None:
        print(f"wrote {export_plot(args.bag, args.plot)}")
    return 0

def _add_bag_commands(subparsers):
    parser = subparsers.add_parser(
        "reindex", help="repair a bag whose recorder was killed",
        description="Drop the incomplete tail of the bag's MCAP file, append its summary and "
                    "footer, and rewrite metadata.yaml (like ros2 bag reindex, plus the repair).")
    parser.add_argument("bag", help="bag folder (or its .mcap file)")
    parser.set_defaults(run=_run_reindex)
    parser = subparsers.add_parser(
        "export", help="export a bag to CSV files and/or a figure",
        description="Export a recorded run: one CSV per topic (SI units) and/or a plot.")
    parser.add_argument("bag", help="bag folder (or its .mcap file)")
    parser.add_argument("--csv", type=Path, metavar="DIR", help="folder for the CSV files")
    parser.add_argument("--plot", type=Path, metavar="FILE", help="figure file (.png, .pdf, ...)")
    parser.set_defaults(run=_run_export)


def _run_reproduce(args):
    results, found, total = reproduction.reproduce(args.out, reproduction.QUICK if args.quick else reproduction.Settings())
    for claim in found:
        print(f"{claim.figure}: {claim.verdict}: {claim.paper}")
    ok, worst, _ = reproduction.verification_summary(results)
    print(f"reproduction: {results.solves} solves, computation {results.compute_s:.1f} s, "
          f"total {total:.1f} s ({'under' if total < reproduction.TIME_TARGET_S else 'OVER'} the "
          f"{reproduction.TIME_TARGET_S:g} s target); wrote {Path(args.out) / 'reproduction.md'}")
    return 0 if ok else 1

def _add_reproduce(subparsers):
    command = subparsers.add_parser(
        "reproduce", help="regenerate the paper's Figs. 2-7 and a claim-by-claim report",
        description="Plan every movement of the paper's Figs. 2-7 on two processes, draw the "
                    "figures and write reproduction.md with each claim and our numbers.")
    command.add_argument("--out", type=Path, default=Path("reproduction_out"),
                         help="output folder for reproduction.md and figures/ "
                              "(default ./reproduction_out)")
    command.add_argument("--quick", action="store_true",
                         help="fewer movements per figure (the tests' set)")
    command.set_defaults(run=_run_reproduce)


def _add_stimulation(subparsers):
    command = subparsers.add_parser(
        "stimulation", help="convert a program to per-channel stimulation (FES), offline",
        description="Convert a planned program (program.json of 'plan') into the pulses of a "
                    "calibrated stimulator, as the fes_stimulation node does: one CSV per "
                    "channel and a figure of drive vs stimulation.")
    command.add_argument("--program", type=Path, required=True, metavar="FILE",
                         help="program.json written by 'plan'")
    command.add_argument("--calibration", type=Path, required=True, metavar="FILE",
                         help="calibration YAML (see config/fes_calibration.yaml)")
    command.add_argument("--frequency", type=float, default=40.0,
                         help="stimulation frequency in Hz (default 40)")
    command.add_argument("--out", type=Path, default=Path("stimulation_out"),
                         help="output folder (default ./stimulation_out)")
    command.add_argument("--no-plot", action="store_true", help="skip stimulation.png")
    command.set_defaults(run=_run_stimulation)


def _run_stimulation(args):
    import csv
    import numpy as np
    from elbow_motor_program.core.errors import InvalidInputError, check_range
    from elbow_motor_program.core.stimulation import (MUSCLES, load_calibration, program_drives,
                                                      stimulation_schedule)
    from elbow_motor_program.core.trajectory import program_from_dict
    try:
        data = json.loads(args.program.read_text())
    except OSError as error:
        raise InvalidInputError(f"cannot read {args.program}: {error.strerror}") from None
    except json.JSONDecodeError as error:
        raise InvalidInputError(f"{args.program} is not valid JSON: {error}") from None
    frequency = check_range("--frequency", args.frequency, 1.0, 200.0, unit="Hz")
    commands, states, params = program_from_dict(data)
    calibration = load_calibration(args.calibration)
    schedule = stimulation_schedule(commands, states, params, calibration, frequency)
    args.out.mkdir(parents=True, exist_ok=True)
    written = []
    for i, channel in enumerate(calibration.channels):
        path = args.out / f"{channel.name}.csv"
        with open(path, "w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(["time [s]", f"{channel.muscle} drive [-]", "pulse_width [s]",
                             "current [A]"])
            for k, time in enumerate(schedule.time):
                width, current = channel.pulse(float(schedule.values[i, k]))
                drive = schedule.drives[MUSCLES.index(channel.muscle), k]
                writer.writerow([f"{time:.6f}", f"{drive:.6g}", f"{width:.6g}", f"{current:.6g}"])
        written.append(path)
        peak = schedule.values[i].max()
        print(f"{channel.name} ({channel.muscle}): {len(schedule.time)} pulses at {frequency:g} Hz, "
              f"peak {channel.modulation} {peak:.4g} (limit {channel.limit:.4g}), largest step "
              f"{np.abs(np.diff(np.concatenate([[0.0], schedule.values[i]]))).max():.4g} "
              f"(max_step {channel.max_step:.4g})")
    if not args.no_plot:
        from elbow_motor_program.plotting import save, stimulation_figure
        fine = np.linspace(commands[0, 0], commands[0, -1], 400)
        figure = stimulation_figure(fine - commands[0, 0],
                                    program_drives(commands, states, params, fine), schedule,
                                    title=f"{args.program} with {args.calibration.name}")
        save(figure, args.out / "stimulation.png")
        written.append(args.out / "stimulation.png")
    print("wrote " + ", ".join(str(path) for path in written))
    return 0


def build_parser():
    parser = argparse.ArgumentParser(
        prog="elbow-motor-program",
        description="Minimal-effort motor programs for the elbow (angles in degrees at this CLI).")
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_plan(subparsers)
    _add_reproduce(subparsers)
    _add_replay(subparsers)
    _add_bag_commands(subparsers)
    _add_stimulation(subparsers)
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
