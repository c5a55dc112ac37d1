"""The ``elbow-motor-program`` command line: every subcommand's arguments and printing.

Degrees appear only here, and are labelled; everything below this module works in SI units.
Messages name the flags (``--ph``, ``--p0``), angles in degrees, as the user typed them.

Model parameters of ``plan`` (any field of ModelParameters, SI units), lowest precedence first:
the defaults (Table 1), ``--params-file`` (the node's ROS 2 parameter YAML, section
``motor_program:`` or ``/**:``, then ``ros__parameters:``; the node's section wins over the
wildcard), ``--param NAME=VALUE`` (repeatable, the last one of a name wins), then the dedicated
flags (``--ri-gain``). Of the node's other settings in the file, ``intervals`` is used unless
``--intervals`` is given; ``tolerance``, ``max_iterations``, ``max_wall_time`` and ``warm_start``
have no CLI option and are reported as ignored; any other key is refused. program.json records
the parameters used and, under ``parameter_sources``, where each non-default value came from.

Exit status: 0 success, 1 no (verified) program could be planned or a replay differs, 2 bad
input (a one-sentence reason on stderr, naming the flag).
"""

import argparse
import json
import math
from pathlib import Path
import signal
import sys
import threading


from elbow_motor_program.core.errors import (ElbowMotorProgramError, InvalidInputError, LogError,
                                             check_range)
from elbow_motor_program.core.names import PLANNER_NODE, UNITS
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS, ModelParameters
from elbow_motor_program.core.planning.ocp import MAX_INTERVALS, MIN_INTERVALS
from elbow_motor_program.core.planning.criteria import CRITERIA
from elbow_motor_program.core.planning.options import SOLVERS, SolverOptions
from elbow_motor_program.core.planning.request import (COACTIVATION_ENDS, COACTIVATION_PRESETS,
                                                       MAX_DURATION, MovementRequest,
                                                       check_coactivation_ends)
from elbow_motor_program.core.planning.service import plan, planner_for
from elbow_motor_program.core.outputs.stimulation import DRIVE_DESIGNS
from elbow_motor_program.recording.bag import reindex
from elbow_motor_program.recording.export import export_csv, export_plot
from elbow_motor_program.recording.replay import replay_offline
from elbow_motor_program.reproduction import reproduce as reproduction

FIG2 = {"p0_deg": 80.0, "pf_deg": 116.0, "p_h": 1.0, "duration": 0.25}
#: The boundary co-activations the CLI offers by name.
ENDS_CHOICES = (*COACTIVATION_ENDS, *COACTIVATION_PRESETS)
DEFAULT_INTERVALS = 100
#: Settings of the motor_program node that a --params-file may hold besides the model
#: parameters and the CLI uses (with the flag that overrides them); the node's other settings
#: are reported as ignored where they differ from their defaults (its parameter table).
FILE_SETTINGS_USED = {"intervals": "--intervals", "solver": "--solver"}
#: Messages between two progress lines of a long export (on stderr).
PROGRESS_EVERY = 50_000


def _add_plan(subparsers):
    plan = subparsers.add_parser(
        "plan", help="plan one movement; writes program.json and program.png",
        description="Plan a minimal-effort movement (defaults: the paper's Fig. 2 movement). "
                    "Model parameters: defaults < --params-file < --param < --ri-gain.")
    plan.add_argument("--p0", type=float, default=FIG2["p0_deg"],
                      help="initial joint angle P0 in DEGREES (0 = full extension; default 80)")
    plan.add_argument("--pf", type=float, default=FIG2["pf_deg"],
                      help="final joint angle Pf in DEGREES (default 116)")
    plan.add_argument("--ph", type=float, default=FIG2["p_h"],
                      help="pulse height P_h, upper bound of N(t), in (0, 1] (default 1)")
    plan.add_argument("--duration", type=_duration, default=FIG2["duration"],
                      help="movement window t_f in SECONDS, or 'auto': chosen by velocity scaling "
                           "against the Fig. 2 movement (Sect. 4.4; default 0.25)")
    plan.add_argument("--intervals", type=int, default=None,
                      help=f"transcription intervals in [{MIN_INTERVALS}, {MAX_INTERVALS}] "
                           f"(default: the --params-file's, else {DEFAULT_INTERVALS})")
    _add_ends_option(plan)
    plan.add_argument("--ri-gain", type=float, default=None,
                      help="reciprocal-inhibition gain r_f = r_e in 1/rad (default 1.0); "
                           "overrides --param r_f/r_e and the --params-file")
    _add_parameter_options(plan)
    plan.add_argument("--solver", choices=SOLVERS, default=None,
                      help=f"NLP solver (default: the --params-file's, else {SolverOptions.solver})")
    plan.add_argument("--criterion", choices=CRITERIA, default=SolverOptions.criterion,
                      help="the criterion minimised: effort (the paper's J = integral of sigma "
                           "beta_dot^2, default) or a rival on the same plant (jerk, "
                           "torque_change, muscle_inputs, constant_stiffness)")
    plan.add_argument("--out", type=Path, default=Path("motor_program_out"),
                      help="output folder, created if missing (default ./motor_program_out)")
    plan.add_argument("--no-plot", action="store_true", help="skip program.png")
    plan.set_defaults(run=_run_plan)


def _add_ends_option(parser):
    parser.add_argument("--ends", choices=ENDS_CHOICES, default="rest",
                        help="co-activation of the start and end rest postures: rest (c_rest at "
                             "both, default), free_equal (chosen, equal), or a preset: "
                             + ", ".join(f"{name} (c(0) = {c0:g}, c(t_f) = {cf:g})"
                                         for name, (c0, cf) in COACTIVATION_PRESETS.items()))


def _add_parameter_options(parser):
    parser.add_argument(
        "--param", type=_assignment, action="append", default=[], metavar="NAME=VALUE",
        help="set one model parameter in SI units (repeatable): "
             + ", ".join(f"{name} [{spec.unit}]" for name, spec in PARAMETER_SPECS.items()))
    parser.add_argument(
        "--params-file", type=Path, metavar="FILE",
        help="the motor_program node's ROS 2 parameter YAML (e.g. config/motor_program.yaml): "
             "its model parameters, and its intervals unless --intervals is given")


def _duration(text):
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds nor 'auto': {text!r}") from None


def _unknown_parameter(name):
    return (f"{name!r} is not a model parameter; the model parameters are "
            + ", ".join(PARAMETER_SPECS))


def _assignment(text):
    """NAME=VALUE of --param, NAME a model parameter (the value is checked with the others)."""
    name, equals, value = text.partition("=")
    name = name.strip()
    if not equals or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    if name not in PARAMETER_SPECS:
        raise argparse.ArgumentTypeError(_unknown_parameter(name))
    return name, value.strip()


def _read_params_file(path):
    """({name: value} of the model parameters, {setting: value} of the node's other settings) of
    the motor_program node in a ROS 2 parameter file, read as the node reads it (rcl's parser,
    through an rclpy node of that name that is never spun: sections ``/**``, ``motor_program``,
    the node's winning), checked against the node's parameter table: a one-sentence
    InvalidInputError naming the file otherwise (an unknown key with the nearest known name)."""
    import difflib

    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from elbow_motor_program.ros.motor_program_node import SCHEMA
    where = f"--params-file {path}"
    if not Path(path).is_file():
        raise InvalidInputError(f"{where}: cannot read it: No such file or directory")
    context = rclpy.context.Context()
    try:
        rclpy.init(context=context, args=["--ros-args", "--params-file", str(path)],
                   signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:
        first = str(error).strip().splitlines()[0].split(", at /")[0]
        raise InvalidInputError(f"{where}: not a ROS 2 parameter file ({first})") from None
    try:
        node = Node(PLANNER_NODE, context=context, start_parameter_services=False,
                    enable_rosout=False)
        parameters = {name: p.value for name, p in node._parameter_overrides.items()}
        node.destroy_node()
    finally:
        context.try_shutdown()
    if not parameters:
        raise InvalidInputError(
            f"{where}: no parameters for '{PLANNER_NODE}' (a ROS 2 parameter file holds "
            f"'{PLANNER_NODE}: {{ros__parameters: {{name: value}}}}' or '/**: ...')")
    model, settings = {}, {}
    for name, value in parameters.items():
        entry = SCHEMA.by_name.get(name)
        if entry is None:
            near = difflib.get_close_matches(name, SCHEMA.by_name, n=1)
            raise InvalidInputError(
                f"{where}: {PLANNER_NODE} has no parameter {name!r}"
                + (f"; did you mean {near[0]!r}?" if near else ""))
        try:
            value = entry.check(value)
        except InvalidInputError as error:
            raise InvalidInputError(f"{where}: {error}") from None
        (model if name in PARAMETER_SPECS else settings)[name] = value
    return model, settings


def model_parameters(args):
    """(ModelParameters, {name: source} of the values that differ from the defaults, the file's
    node settings) from defaults < --params-file < --param < --ri-gain."""
    values, sources, settings = {}, {}, {}
    if args.params_file is not None:
        model, settings = _read_params_file(args.params_file)
        values.update(model)
        sources.update(dict.fromkeys(model, f"--params-file {args.params_file}"))
    for name, value in args.param:
        values[name], sources[name] = value, f"--param {name}={value}"
    if getattr(args, "ri_gain", None) is not None:
        check_range("--ri-gain", args.ri_gain, PARAMETER_SPECS["r_f"].low,
                    PARAMETER_SPECS["r_f"].high, unit="1/rad")
        for name in ("r_f", "r_e"):
            values[name], sources[name] = args.ri_gain, f"--ri-gain {args.ri_gain:g}"
    try:
        params = ModelParameters(**values)
    except InvalidInputError as error:
        # The sentence starts with the parameter's name: say where its value came from.
        name = str(error).split(" ", 1)[0]
        raise InvalidInputError(f"{sources.get(name, name)}: {error}") from None
    defaults = ModelParameters()
    changed = {name: source for name, source in sources.items()
               if getattr(params, name) != getattr(defaults, name)}
    return params, changed, settings


def _intervals(args, settings):
    if args.intervals is not None:
        value, name = args.intervals, "--intervals"
    elif "intervals" in settings:
        value, name = settings["intervals"], f"--params-file {args.params_file}: intervals"
    else:
        return DEFAULT_INTERVALS
    if isinstance(value, bool) or not isinstance(value, int):
        raise InvalidInputError(f"{name} = {value!r} is not a whole number")
    return int(check_range(name, value, MIN_INTERVALS, MAX_INTERVALS))


def _checked_request(args, params):
    """The MovementRequest of the flags (duration None for 'auto'), checked with the flags'
    names and the angles in degrees."""
    low, high = math.degrees(params.theta_min), math.degrees(params.theta_max)
    for flag, value in (("--p0", args.p0), ("--pf", args.pf)):
        check_range(flag, value, -math.inf, math.inf, unit="deg")
        if not low - 1e-9 <= value <= high + 1e-9:
            raise InvalidInputError(
                f"{flag} = {value:g} deg is outside the joint range [{low:g}, {high:g}] deg "
                f"(constraint (9); theta_min, theta_max)")
    check_range("--ph", args.ph, 0.0, 1.0, low_open=True)
    duration = None
    if args.duration != "auto":
        try:
            duration = check_range("--duration", args.duration, 0.0, MAX_DURATION, unit="s",
                                   low_open=True)
        except InvalidInputError as error:
            raise InvalidInputError(
                f"{error}; give the movement window in seconds, or 'auto' to choose it by "
                f"velocity scaling") from None
    elif args.p0 == args.pf:
        raise InvalidInputError(
            f"--duration auto: velocity scaling needs a movement, but --p0 = --pf = {args.p0:g} deg")
    try:
        check_coactivation_ends(args.ends, args.ph)
    except InvalidInputError as error:
        raise InvalidInputError(f"--ends {args.ends} with --ph {args.ph:g}: {error}") from None
    return MovementRequest(math.radians(args.p0), math.radians(args.pf), args.ph, duration,
                           args.ends)


def _output_folder(path):
    """Refuse, before any solve, an --out that cannot become a folder."""
    for folder in (path, *path.parents):
        if folder.exists():
            if not folder.is_dir():
                raise InvalidInputError(
                    f"--out {path}: {folder} is an existing file, not a folder; give a folder "
                    f"for program.json and program.png")
            return


def _run_plan(args):
    params, sources, settings = model_parameters(args)
    ignored = []
    if settings:
        from elbow_motor_program.ros.motor_program_node import SCHEMA
        ignored = [f"{name} = {value!r}" for name, value in settings.items()
                   if name not in FILE_SETTINGS_USED and value != SCHEMA.by_name[name].default]
    intervals = _intervals(args, settings)
    request = _checked_request(args, params)
    _output_folder(args.out)
    if ignored:
        print(f"note: --params-file {args.params_file}: ignored {', '.join(ignored)} (no CLI "
              f"option; the CLI plans cold with the default solver options)", file=sys.stderr)
    solver = args.solver or settings.get("solver", SolverOptions.solver)
    if solver not in SOLVERS:
        raise InvalidInputError(f"--params-file {args.params_file}: solver = {solver!r} is not one "
                                f"of {', '.join(SOLVERS)}")
    planner = planner_for(intervals, SolverOptions(solver=solver, criterion=args.criterion))
    try:
        program = plan(request, params, planner=planner)
    except ElbowMotorProgramError as error:
        if request.duration is not None:
            raise
        # The inputs are checked above: what remains is a movement that cannot be planned.
        text = str(error).replace("velocity scaling (duration = 0)", "velocity scaling")
        print(f"elbow-motor-program plan: no program could be planned with --duration auto: "
              f"{text}", file=sys.stderr)
        return 1
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InvalidInputError(f"--out {args.out}: cannot create it: {error.strerror}") from None
    data = program.to_dict()
    data["intervals"] = planner.intervals
    data["parameter_sources"] = sources
    (args.out / "program.json").write_text(json.dumps(data, indent=1, allow_nan=False))
    written = [args.out / "program.json"]
    if not args.no_plot:
        from elbow_motor_program.plotting import program_figure, save
        save(program_figure(program), args.out / "program.png")
        written.append(args.out / "program.png")
    print(program.message)
    verification = program.verification
    if math.isfinite(verification.final_error_deg):
        print(f"re-simulation ({verification.method}): final error "
              f"{verification.final_error_deg:.2e} deg, largest deviation "
              f"{verification.max_deviation_deg:.2e} deg")
    else:
        print(f"re-simulation: {verification.method}")
    for sentence in program.solver.active_bounds:
        print(f"  active: {sentence}")
    print("wrote " + ", ".join(str(path) for path in written))
    return 0 if program.success else 1


def _positive(text):
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def _non_negative(text):
    value = _number(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be zero or positive, got {text}")
    return value


def _number(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


#: Flags of live republishing (their defaults) and of --offline re-execution.
LIVE_OPTIONS = {"rate": 1.0, "topics": None, "loop": False, "wait_for": None, "delay": 0.5}
OFFLINE_OPTIONS = {"tolerance": 1e-6}


def _flag(name):
    return "--" + name.replace("_", "-")


def _run_replay(args):
    own, other = (OFFLINE_OPTIONS, LIVE_OPTIONS) if args.offline else (LIVE_OPTIONS, OFFLINE_OPTIONS)
    stray = " and ".join(_flag(name) for name in other if getattr(args, name) not in (None, False))
    if stray and args.offline:
        raise InvalidInputError(f"{stray}: only for live republishing; --offline re-executes the "
                                f"bag untimed, without ROS: drop {stray} or --offline")
    if stray:
        raise InvalidInputError(f"{stray}: only with --offline (live republishing compares nothing)")
    for name, default in own.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
    damaged = _damage_warning(args.bag, "replay")
    if not args.offline:
        from elbow_motor_program.ros.bag_player_node import main as play
        code = play(args.bag, rate=args.rate, topics=args.topics, loop=args.loop,
                    delay=args.delay, wait_for=args.wait_for or ())
        return code or (1 if damaged else 0)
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
    return 0 if ok and not damaged else 1


def _schemas():
    """The chain's nodes' parameter tables: {executable: Schema}."""
    from elbow_motor_program.ros.fes_device_node import SCHEMA as DEVICE
    from elbow_motor_program.ros.fes_stimulation_node import SCHEMA as STIMULATION
    from elbow_motor_program.ros.motor_program_node import SCHEMA as PLANNER
    from elbow_motor_program.ros.recorder_node import SCHEMA as RECORDER
    from elbow_motor_program.ros.spinal_plant_node import SCHEMA as PLANT
    return {"motor_program_server": PLANNER, "spinal_plant": PLANT,
            "motor_program_recorder": RECORDER,
            "fes_stimulation": STIMULATION, "fes_device": DEVICE}


def _config_files():
    """{path in the repository: text} of the parameter files generated from the nodes' tables."""
    from elbow_motor_program.ros.parameter_schema import chain_file, node_file
    schemas = _schemas()
    files = {f"config/{schemas[executable].node}.yaml": node_file(schemas[executable], executable)
             for executable in ("motor_program_server", "spinal_plant", "fes_stimulation",
                                "fes_device")}
    files["config/elbow.yaml"] = chain_file([schemas[executable] for executable in
                                             ("motor_program_server", "spinal_plant",
                                              "motor_program_recorder")])
    return files


def _readme_tables(text):
    """README.md with each node's parameter table (between its markers) made from its table."""
    for schema in _schemas().values():
        begin = f"<!-- parameters of {schema.node}: generated by `elbow-motor-program config` -->"
        end = f"<!-- end of the parameters of {schema.node} -->"
        if begin in text and end in text:
            head, rest = text.split(begin, 1)
            text = head + begin + "\n" + schema.markdown() + "\n" + end + rest.split(end, 1)[1]
    return text


def _add_config(subparsers):
    parser = subparsers.add_parser(
        "config", help="write the parameter files config/*.yaml from the nodes' tables",
        description="Generate config/<node>.yaml (motor_program, spinal_plant, fes_stimulation, "
                    "fes_device), config/elbow.yaml and the README's parameter tables from the "
                    "nodes' parameter tables (their defaults, units, ranges), or with --check "
                    "say whether the files in --root agree.")
    parser.add_argument("--root", type=Path, default=Path("."),
                        help="the repository (default: the current folder)")
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if they differ")
    parser.set_defaults(run=_run_config)


def _run_config(args):
    stale = []
    readme = args.root / "README.md"
    files = dict(_config_files())
    if readme.is_file():
        files["README.md"] = _readme_tables(readme.read_text())
    for relative, text in files.items():
        path = args.root / relative
        if args.check:
            if not path.is_file() or path.read_text() != text:
                stale.append(relative)
        else:
            path.write_text(text)
            print(f"wrote {path}")
    if stale:
        print("differ from the nodes' tables: " + ", ".join(stale) + " (run elbow-motor-program "
              "config)", file=sys.stderr)
        return 1
    return 0


def _add_identify(subparsers):
    from elbow_motor_program.recording.identify_csv import (BLOCK_SECONDS, DEFAULT_FIT,
                                                            FIT_PARAMETERS, INTERVALS, REPLICATES)
    parser = subparsers.add_parser(
        "identify", help="fit the model to a recorded run: a bag, or a CSV of time and angle",
        description="A bag (folder or .mcap) of this package's plant: estimate the flexor and "
                    "extensor strength (kappa_f, kappa_e), the inertia, the viscosity "
                    "(viscosity_ratio) and an external torque from its joint states (theta, "
                    "theta_dot and the net muscle torque, effort), with the closed loop's "
                    "moving-horizon estimator. A CSV file (a lab's recording, no commands): "
                    "a header row with the columns time [s] and angle [rad] or angle_deg "
                    "[deg] (other columns, e.g. EMG, are ignored); the movement is taken as "
                    "the model's optimal program (the paper's hypothesis) and --fit's "
                    "parameters are fitted by least squares between the planned and the "
                    "measured angle, their std from a moving-block bootstrap of the residuals "
                    f"({BLOCK_SECONDS * 1000:g} ms blocks) and the neighbouring local optima "
                    "from a profile of the cost along the onset. Either way each estimate is "
                    "printed with its standard deviation; the other model parameters are the "
                    "nominal ones (--params-file, --param).")
    parser.add_argument("bag", metavar="RUN",
                        help="bag folder (or its .mcap file), or a .csv file")
    parser.add_argument("--no-torque", action="store_true",
                        help="bag: ignore the measured torque (then the inertia is not "
                             "identifiable: it is held at its nominal value)")
    csv_options = parser.add_argument_group("CSV files")
    csv_options.add_argument(
        "--fit", default=",".join(DEFAULT_FIT), metavar="NAMES",
        help=f"comma-separated parameters to fit (default {','.join(DEFAULT_FIT)}): "
             + ", ".join(f"{name} [{unit}]" for name, (unit, _, _) in FIT_PARAMETERS.items())
             + "; kappa scales kappa_f and kappa_e together. From the angle alone only "
               "kappa/inertia and kappa*P_h/inertia are identifiable")
    csv_options.add_argument("--ph", type=_positive, default=None,
                             help="pulse height P_h of the planned movements (held unless "
                                  "--fit names p_h, then its start value); default 1")
    csv_options.add_argument("--intervals", type=int, default=INTERVALS,
                             help=f"planner grid of the fit (default {INTERVALS})")
    csv_options.add_argument("--bootstrap", type=int, default=REPLICATES, metavar="N",
                             help=f"bootstrap replicates (default {REPLICATES})")
    csv_options.add_argument("--refit", action="store_true",
                             help="refit every bootstrap replicate by least squares (a solve "
                                  "per evaluation: slow) instead of one Gauss-Newton step "
                                  "linearised at the fit")
    csv_options.add_argument("--no-profile", action="store_true",
                             help="skip the profile of the cost along the onset")
    csv_options.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    csv_options.add_argument("--out", type=Path, default=None, metavar="DIR",
                             help="write DIR/fit.json (values, std, data and fitted angle, SI)")
    _add_parameter_options(parser)
    parser.set_defaults(run=_run_identify)


def _is_csv(path):
    return Path(path).suffix.lower() == ".csv"


def _run_identify(args):
    params, _, _ = model_parameters(args)
    if _is_csv(args.bag):
        return _run_identify_csv(args, params)
    stray = [flag for flag, used in (("--fit", args.fit != _default_fit()), ("--ph", args.ph),
                                     ("--out", args.out), ("--refit", args.refit),
                                     ("--no-profile", args.no_profile)) if used]
    if stray:
        raise InvalidInputError(f"{' and '.join(stray)}: only for a CSV file; {args.bag} is "
                                f"read as a bag")
    from elbow_motor_program.recording.identify import identify_bag
    damaged = _damage_warning(args.bag, "identify")
    result = identify_bag(args.bag, params, use_torque=not args.no_torque)
    print(f"identified from {result.samples} residuals of {args.bag} "
          f"({'theta, theta_dot and torque' if result.used_torque else 'theta and theta_dot'}):")
    for line in result.lines():
        print("  " + line)
    return 1 if damaged else 0


def _default_fit():
    from elbow_motor_program.recording.identify_csv import DEFAULT_FIT
    return ",".join(DEFAULT_FIT)


def _run_identify_csv(args, params):
    from elbow_motor_program.recording.identify_csv import (FitFailure, check_fit_names,
                                                            identify_csv, read_angle_csv)
    if args.no_torque:
        raise InvalidInputError(f"--no-torque: only for a bag; {args.bag} is a CSV file (it "
                                f"holds no torque)")
    names = check_fit_names(name.strip() for name in args.fit.split(",") if name.strip())
    if args.ph is not None:
        check_range("--ph", args.ph, 0.0, 1.0, low_open=True)
    if args.bootstrap < 2:
        raise InvalidInputError(f"--bootstrap = {args.bootstrap}: at least 2 replicates are "
                                f"required for a standard deviation")
    if args.out is not None:
        _output_folder(args.out)
    recording = read_angle_csv(args.bag, params)
    given = {} if args.ph is None else {"p_h": args.ph}
    try:
        result = identify_csv(recording, params, names, given, intervals=args.intervals,
                              replicates=args.bootstrap, refit=args.refit, seed=args.seed,
                              profile_onset=not args.no_profile)
    except FitFailure as error:
        print(f"elbow-motor-program identify: {error}", file=sys.stderr)
        return 1
    ignored = (f"; ignored: {', '.join(recording.ignored)} (EMG and other columns are not "
               f"used)" if recording.ignored else "")
    print(f"identified from {result.samples} samples of {args.bag} (time, "
          f"{recording.angle_column}{ignored}):")
    held = "" if "p_h" in names else f", P_h {result.program.request.p_h:g} held"
    print(f"  the movement as the model's optimal program ({args.intervals} intervals{held}): "
          f"RMS residual {math.degrees(result.rms):.3g} deg, {result.solves} solves, "
          f"{result.replicates} {'refitted' if result.refit else 'linearised'} bootstrap "
          f"replicates of {result.block}-sample blocks")
    for line in result.lines(degrees=True):
        print("  " + line)
    if result.profile is not None:
        print(f"  profile along the onset, onset [s] (delta chi^2): {result.profile_line()}")
    for note in result.notes:
        print(f"  note: {note}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "fit.json").write_text(json.dumps(result.to_dict(recording), indent=1,
                                                      allow_nan=False))
        print(f"wrote {args.out / 'fit.json'}")
    return 0


def _add_replay(subparsers):
    parser = subparsers.add_parser(
        "replay", help="republish a bag on ROS topics, or re-execute it offline",
        description="Republish a recorded run with its original timing (like ros2 bag play), "
                    "or with --offline re-execute its programs in the plant simulator without "
                    "ROS and compare with the recorded joint states.")
    parser.add_argument("bag", help="bag folder (or its .mcap file)")
    parser.add_argument("--rate", type=_positive, default=None,
                        help="playback speed factor > 0 (default 1: real time)")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics")
    parser.add_argument("--loop", action="store_true", help="replay again and again")
    parser.add_argument("--wait-for", nargs="+", metavar="TOPIC",
                        help="start once these topics have subscribers (e.g. the controller's "
                             "/joint_states): discovery can take seconds")
    parser.add_argument("--delay", type=_non_negative, default=None,
                        help="seconds to wait before playing, after --wait-for (default 0.5)")
    parser.add_argument("--offline", action="store_true",
                        help="re-execute in the plant simulator instead (no ROS); the live "
                             "options above are refused with it")
    parser.add_argument("--tolerance", type=_non_negative, default=None,
                        help="--offline only: largest accepted |theta difference| in rad "
                             "(default 1e-6); exit status 1 beyond it")
    parser.set_defaults(run=_run_replay)


def _run_reindex(args):
    report = reindex(args.bag)
    if report.was_complete:
        print(f"{report.mcap_path} was complete; metadata.yaml rewritten "
              f"({report.messages} messages in {report.chunks} chunks)")
        return 0
    print(f"recovered {report.mcap_path}: {report.messages} messages from {report.chunks} intact "
          f"chunks; summary, footer and metadata.yaml written; original kept as {report.original}")
    start = min([report.start_time] + [c.start_time for c in report.dropped_chunks])
    for chunk in report.dropped_chunks:
        count = "unknown number of" if chunk.messages is None else chunk.messages
        print(f"  dropped corrupt chunk at bytes {chunk.offset}-{chunk.offset + chunk.length} "
              f"({count} messages, log time {(chunk.start_time - start) * 1e-9:.3f}-"
              f"{(chunk.end_time - start) * 1e-9:.3f} s from the first): {chunk.reason}")
    if report.tail_bytes:
        what = ("summary only, no messages" if report.tail_after_data
                else "incomplete records: its messages cannot be counted")
        print(f"  dropped incomplete tail: bytes {report.tail_offset}-"
              f"{report.tail_offset + report.tail_bytes} ({report.tail_bytes} bytes; {what})")
    if report.unknown_channel_messages:
        print(f"  dropped {report.unknown_channel_messages} messages of channels without a "
              f"definition in the file")
    return 0

def _damage_warning(bag, command):
    """Print what is missing from ``bag`` (a sentence on stderr); whether it is damaged."""
    from elbow_motor_program.recording.bag import BagReader
    damage = BagReader(bag).damage()
    if damage:
        print(f"elbow-motor-program {command}: warning: {damage}", file=sys.stderr)
    return damage is not None


def _run_export(args):
    if args.csv is None and args.plot is None:
        raise LogError("nothing to export: give --csv DIR and/or --plot FILE")
    window = (args.start, args.end)
    if window != (None, None) and args.plot is None:
        raise InvalidInputError("--from/--to choose the window of --plot; the CSV files hold "
                                "every message: give --plot FILE")
    if None not in window and not args.end > args.start:
        raise InvalidInputError(f"--to {args.end:g} s must be after --from {args.start:g} s")
    if args.plot is not None:
        from elbow_motor_program.plotting import figure_format
        try:
            figure_format(args.plot)  # before reading the bag: a typo costs nothing
        except InvalidInputError as error:
            raise InvalidInputError(f"--plot {error}") from None

    def progress(line):
        print(f"export: {line}", file=sys.stderr, flush=True)

    damaged = _damage_warning(args.bag, "export")
    if args.csv is not None:
        written = export_csv(args.bag, args.csv, progress=progress, every=PROGRESS_EVERY)
        print(f"wrote {len(written)} topic files to {args.csv}")
    if args.plot is not None:
        print("wrote " + str(export_plot(args.bag, args.plot, start=args.start, end=args.end,
                                         progress=progress, every=PROGRESS_EVERY)))
    return 1 if damaged else 0


def _add_export_options(parser):
    """The plot window of ``export`` (its other options are in :func:`_add_bag_commands`)."""
    parser.add_argument("--from", dest="start", type=_non_negative, metavar="SECONDS",
                        help="--plot: start of the plotted window, in s from the bag's first "
                             "message (default: the start); --plot's folder is created if missing")
    parser.add_argument("--to", dest="end", type=_positive, metavar="SECONDS",
                        help="--plot: end of the plotted window, in s from the bag's first "
                             "message (default: the end)")

def _add_bag_commands(subparsers):
    parser = subparsers.add_parser(
        "reindex", help="repair a bag whose recorder was killed or whose file is damaged",
        description="Rewrite the bag's MCAP file from every intact chunk (skipping corrupt "
                    "chunks and the incomplete tail, each reported), with summary and footer, "
                    "keeping the original as <name>.mcap.orig; then rewrite metadata.yaml. A "
                    "complete bag only gets metadata.yaml rewritten (like ros2 bag reindex).")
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
    settings = reproduction.QUICK if args.quick else reproduction.Settings()
    store = None
    if args.monte_carlo is not None:
        from elbow_motor_program.cluster.sampling import read_store
        store = read_store(args.monte_carlo)
    results, found, total = reproduction.reproduce(args.out, settings, monte_carlo=store)
    for claim in found:
        print(f"{claim.figure}: {claim.verdict}: {claim.paper}")
    ok, _, _ = reproduction.verification_summary(results)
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
    command.add_argument("--monte-carlo", type=Path, metavar="FILE",
                         help="a stored Monte Carlo run (`montecarlo --out FILE`) to report")
    command.set_defaults(run=_run_reproduce)


def _add_montecarlo(subparsers):
    command = subparsers.add_parser(
        "montecarlo", help="how robust each verdict is over the open model parameters (Dask)",
        description="Draw the parameters the paper leaves open or gives without a tolerance "
                    "(r, c_rest, b, B's factor, kappa; +-20 %%, flexor and extensor apart), plan "
                    "the reproduction's quick set for each sample and grade every claim, on "
                    "Dask (a LocalCluster, or --scheduler); run the same command to resume.")
    command.add_argument("--samples", type=int, required=True,
                         help="samples besides the nominal parameters (a Latin hypercube)")
    command.add_argument("--out", type=Path, required=True,
                         help="the store (JSON lines), created or resumed")
    command.add_argument("--workers", type=int, default=2,
                         help="local Dask worker processes (default 2: both cores)")
    command.add_argument("--scheduler", metavar="ADDRESS",
                         help="an existing Dask scheduler (tcp://host:port) instead of a LocalCluster")
    command.add_argument("--seed", type=int, default=None, help="the draw's seed (default 20)")
    command.set_defaults(run=_run_montecarlo)


def _run_montecarlo(args):
    from elbow_motor_program.cluster.sampling import read_store, run_samples
    from elbow_motor_program.reproduction import monte_carlo, survival
    if args.samples < 0:
        raise InvalidInputError(f"--samples = {args.samples} must be zero or more")
    if args.workers < 1:
        raise InvalidInputError(f"--workers = {args.workers} must be at least 1")
    seed = monte_carlo.SEED if args.seed is None else args.seed
    started = "resuming" if args.out.exists() else "starting"
    print(f"{started} {args.out}: {args.samples} samples and the nominal parameters on "
          f"{args.scheduler or f'{args.workers} local Dask workers'}", file=sys.stderr)
    try:
        summary = run_samples(args.out, monte_carlo.evaluate, monte_carlo.draw(args.samples, seed),
                              monte_carlo.config(args.samples, seed), scheduler=args.scheduler,
                              workers=args.workers)
    except KeyboardInterrupt:
        print(f"\nelbow-motor-program montecarlo: interrupted; the finished samples are kept in "
              f"{args.out}: run the same command to compute the rest", file=sys.stderr)
        return 130
    _, records = read_store(args.out)
    tally, nominal, failed, walls = survival.summarise(records)
    agree = survival.survival(tally, nominal)
    survivors = sum(share >= survival.SURVIVES for share in agree.values())
    print(f"wrote {summary.path}: {summary.computed} samples computed in {summary.wall_s:.1f} s on "
          f"{summary.workers} workers ({summary.rate * 60:.2f} samples/min), {summary.kept} kept "
          f"from an earlier run, {len(failed)} not plannable; {survivors} of {len(agree)} verdicts "
          f"survive (>= {survival.SURVIVES:.0%} of the samples agree with the nominal one)")
    return 0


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
    command.add_argument("--drive-design", choices=DRIVE_DESIGNS, default=DRIVE_DESIGNS[0],
                         help="pulse drives: 'matched' (default: period means corrected so the "
                              "model's stimulated muscles follow the plan) or 'period_mean'")
    command.add_argument("--no-plot", action="store_true", help="skip stimulation.png")
    command.set_defaults(run=_run_stimulation)


def _run_stimulation(args):
    import csv
    import numpy as np
    from elbow_motor_program.core.errors import InvalidInputError, check_range
    from elbow_motor_program.core.outputs.stimulation import (MUSCLES, load_calibration, program_drives,
                                                      stimulation_schedule)
    from elbow_motor_program.core.outputs.trajectory import program_from_dict
    try:
        data = json.loads(args.program.read_text())
    except OSError as error:
        raise InvalidInputError(f"cannot read {args.program}: {error.strerror}") from None
    except json.JSONDecodeError as error:
        raise InvalidInputError(f"{args.program} is not valid JSON: {error}") from None
    frequency = check_range("--frequency", args.frequency, 1.0, 200.0, unit="Hz")
    commands, states, params = program_from_dict(data)
    calibration = load_calibration(args.calibration)
    schedule = stimulation_schedule(commands, states, params, calibration, frequency,
                                    design=args.drive_design)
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


def _add_library(subparsers):
    parser = subparsers.add_parser(
        "library", help="program libraries: `library build` computes one on Dask",
        description="Program libraries over (amplitude, P_h, duration): any (P0, Pf) of a "
                    "library amplitude is answered from it by shifting (and mirroring).")
    commands = parser.add_subparsers(dest="library_command", required=True)
    build = commands.add_parser(
        "build", help="compute a library (resumable: finished entries are kept)",
        description="Compute every (amplitude, P_h, duration) entry with Dask (a LocalCluster, or "
                    "--scheduler) into one HDF5 file; run the same command again to resume.")
    build.add_argument("--amplitudes", type=float, nargs="+", required=True, metavar="DEG",
                       help="movement amplitudes Pf - P0 in DEGREES (negative: extension)")
    build.add_argument("--pulse-heights", type=float, nargs="+", required=True, metavar="P_H",
                       help="pulse heights P_h in (0, 1]")
    build.add_argument("--durations", type=float, nargs="+", required=True, metavar="SECONDS",
                       help="movement windows t_f in SECONDS")
    build.add_argument("--out", type=Path, required=True, help="the library file (.h5)")
    build.add_argument("--workers", type=int, default=2,
                       help="local Dask worker processes (default 2: both cores)")
    build.add_argument("--scheduler", metavar="ADDRESS",
                       help="an existing Dask scheduler (tcp://host:port) instead of a LocalCluster")
    build.add_argument("--intervals", type=int, default=None,
                       help=f"transcription intervals (default: the --params-file's, else "
                            f"{DEFAULT_INTERVALS})")
    build.add_argument("--solver", choices=SOLVERS, default=SolverOptions.solver,
                       help=f"NLP solver (default {SolverOptions.solver})")
    _add_ends_option(build)
    _add_parameter_options(build)
    build.set_defaults(run=_run_library)


def _run_library(args):
    from elbow_motor_program.cluster.library_build import build_library
    params, _, settings = model_parameters(args)
    intervals = _intervals(args, settings)
    if args.workers < 1:
        raise InvalidInputError(f"--workers = {args.workers} must be at least 1")
    amplitudes = []
    for value in args.amplitudes:
        check_range("--amplitudes", value, -math.inf, math.inf, unit="deg")
        amplitudes.append(math.radians(value))
    started = "resuming" if args.out.exists() else "building"
    print(f"{started} {args.out}: {len(amplitudes)} amplitudes x {len(args.pulse_heights)} pulse "
          f"heights x {len(args.durations)} durations on "
          f"{args.scheduler or f'{args.workers} local Dask workers'}", file=sys.stderr)
    try:
        summary = build_library(args.out, amplitudes, args.pulse_heights, args.durations, params,
                                intervals, SolverOptions(solver=args.solver),
                                scheduler=args.scheduler, workers=args.workers,
                                coactivation_ends=args.ends)
    except KeyboardInterrupt:
        print(f"\nelbow-motor-program library build: interrupted; the finished programs are kept "
              f"in {args.out}: run the same command to compute the rest", file=sys.stderr)
        return 130
    print(f"wrote {summary.path}: {summary.computed} programs computed in {summary.wall_s:.1f} s "
          f"({summary.rate:.1f} programs/s), {summary.kept} kept from an earlier run, "
          f"{summary.succeeded} of the computed successful, {summary.total} in the library")
    return 0


def build_parser():
    parser = argparse.ArgumentParser(
        prog="elbow-motor-program",
        description="Minimal-effort motor programs for the elbow (angles in degrees at this CLI).")
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_plan(subparsers)
    _add_reproduce(subparsers)
    _add_montecarlo(subparsers)
    _add_replay(subparsers)
    _add_bag_commands(subparsers)
    _add_library(subparsers)
    _add_compile(subparsers)
    _add_identify(subparsers)
    _add_config(subparsers)
    _add_export_options(subparsers.choices["export"])
    _add_stimulation(subparsers)
    return parser


def _add_compile(subparsers):
    parser = subparsers.add_parser(
        "compile", help="compile the planner's NLP functions into the cache (make build does)",
        description="Generate C for the NLP functions of each solver on a grid, compile it with "
                    "gcc -O1 (one process per core) and cache it ($ELBOW_MOTOR_PROGRAM_CACHE or "
                    "~/.cache/elbow_motor_program); planners then evaluate compiled code "
                    "(SolverOptions.compiled = 'auto'). An existing entry is kept.")
    parser.add_argument("--intervals", type=int, default=DEFAULT_INTERVALS,
                        help=f"transcription intervals (default {DEFAULT_INTERVALS})")
    parser.add_argument("--solver", choices=SOLVERS, nargs="+", default=[SolverOptions.solver],
                        help=f"NLP solvers (default {SolverOptions.solver})")
    parser.add_argument("--variants", nargs="+", default=["rest"],
                        help="OCP variants: rest (movements), free_equal, stop (the closed loop's "
                             "planned stops); default rest")
    parser.set_defaults(run=_run_compile)


def _run_compile(args):
    from elbow_motor_program.core.planning.ocp import precompile
    intervals = int(check_range("--intervals", args.intervals, MIN_INTERVALS, MAX_INTERVALS))
    for solver, variant, library, seconds, state in precompile(
            intervals, tuple(args.solver), variants=tuple(args.variants)):
        print(f"{solver} {variant} on {intervals} intervals: {state} in {seconds:.1f} s ({library})")
    return 0


def main(argv=None):
    args = build_parser().parse_args(argv)
    previous = None
    if args.command in ("plan", "compile") and threading.current_thread() is threading.main_thread():
        # nothing to keep: Ctrl-C ends at once, even inside CasADi's C code (a Python handler
        # would wait for it: 8.8 s while an NLP is built), without a traceback
        previous = signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        return args.run(args)
    except ElbowMotorProgramError as error:
        print(f"elbow-motor-program {args.command}: error: {error}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


if __name__ == "__main__":
    sys.exit(main())
