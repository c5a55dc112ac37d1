"""``export`` and ``replay`` as a user meets them: refused options, figure files, plot windows,
labelled program arrivals, the controller-facing outputs on the plot, progress lines (bags
written with the real BagWriter)."""

from builtin_interfaces.msg import Duration, Time
from elbow_motor_program_interfaces.msg import ImpedanceTrajectory, StimulationCommand
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from elbow_motor_program import plotting
from elbow_motor_program.apps.cli import main
from elbow_motor_program.core.names import (IMPEDANCE_TOPIC, JOINT_NAME, JOINT_STATES_TOPIC,
                                            JOINT_TRAJECTORY_TOPIC, PROGRAM_TOPIC,
                                            STIMULATION_TOPIC)
from elbow_motor_program.recording.bag import BagWriter
from elbow_motor_program.recording.export import export_csv, export_plot, run_figure

START_NS = 1_700_000_000_000_000_000
RATE_HZ = 50          # joint states per second
LENGTH_S = 10.0       # the bag's length
ARRIVALS_S = (1.0, 4.0, 7.5)  # program arrivals


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """10 s of joint states of the elbow and three program arrivals."""
    path = tmp_path_factory.mktemp("bags") / "run"
    with BagWriter(path) as writer:
        joints = writer.add_topic(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState")
        programs = writer.add_topic(PROGRAM_TOPIC, "std_msgs/msg/Float64MultiArray")
        events = [(round(1e9 * s), programs, Float64MultiArray(data=[0.0, 1.0, 0.5]))
                  for s in ARRIVALS_S]
        events += [(round(1e9 * k / RATE_HZ), joints, JointState(
            name=[JOINT_NAME], position=[0.01 * k], velocity=[0.5], effort=[0.0]))
            for k in range(int(LENGTH_S * RATE_HZ) + 1)]
        for offset, channel, message in sorted(events, key=lambda event: event[0]):
            writer.write(channel, serialize_message(message), START_NS + offset)
    return path


#: The y labels of the four axes every plot has.
BASE_LABELS = ["angle (rad)", "velocity (rad/s)", "(-)", "torque (N·m)"]
#: The plant clock of the outputs bag: its own origin, running at half the log-time rate (as with
#: the plant's simulated_time_per_tick), so that a stamp read as log time lands elsewhere.
CLOCK_NS, CLOCK_RATE = 5_000_000_000, 0.5
#: Placement of a stamped sample on the time axis [s]: float64 rounding of ns counts of seconds.
PLACEMENT = 1e-9
#: The outputs bag's schedules: (log time of the message [s], header stamp [s of plant clock, 0 =
#: start on arrival], time_from_start [s of plant clock]) and where their samples belong [s].
SCHEDULES = [(1.5, 1.0, (0.0, 0.25, 0.5)), (6.0, 0, (0.0, 0.5))]
PLACED = [2.0, 2.5, 3.0, np.nan, 6.0, 7.0]
PULSES_S = 2.0 + np.arange(20) * 0.05  # stimulation pulses: 40 Hz of plant clock, from 2 s


def plant_time(seconds):
    return Time(**dict(zip(("sec", "nanosec"),
                           divmod(CLOCK_NS + round(1e9 * seconds), 1_000_000_000))))


@pytest.fixture(scope="module")
def outputs_bag(tmp_path_factory):
    """10 s of joint states stamped with the plant clock, two joint trajectories and impedance
    schedules (one stamped, one to start on arrival) and 20 stimulation pulses, the biceps
    modulating pulse width, the triceps current."""
    path = tmp_path_factory.mktemp("bags") / "outputs"
    with BagWriter(path) as writer:
        joints = writer.add_topic(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState")
        trajectories = writer.add_topic(JOINT_TRAJECTORY_TOPIC, "trajectory_msgs/msg/JointTrajectory")
        impedances = writer.add_topic(IMPEDANCE_TOPIC,
                                      "elbow_motor_program_interfaces/msg/ImpedanceTrajectory")
        pulses = writer.add_topic(STIMULATION_TOPIC,
                                  "elbow_motor_program_interfaces/msg/StimulationCommand")
        events = [(k / RATE_HZ, joints, JointState(
            header=Header(stamp=plant_time(CLOCK_RATE * k / RATE_HZ)), name=[JOINT_NAME],
            position=[0.01 * k], velocity=[0.5], effort=[0.0]))
            for k in range(int(LENGTH_S * RATE_HZ) + 1)]
        for log_s, stamp_s, offsets in SCHEDULES:
            header = Header(stamp=plant_time(stamp_s) if stamp_s else Time())
            durations = [Duration(sec=0, nanosec=round(1e9 * offset)) for offset in offsets]
            ramp = [1.0 + offset for offset in offsets]
            # every array filled, as the planner does: serialize_message gives a point with an
            # empty effort array trailing bytes that rosbags' decoder refuses
            events.append((log_s, trajectories, JointTrajectory(
                header=header, joint_names=["shoulder", JOINT_NAME], points=[JointTrajectoryPoint(
                    positions=[0.0, position], velocities=[0.0, 1.0], accelerations=[0.0, 0.0],
                    effort=[0.0, 0.0], time_from_start=duration)
                    for position, duration in zip(ramp, durations)])))
            events.append((log_s, impedances, ImpedanceTrajectory(
                header=header, joint_name=JOINT_NAME, time_from_start=durations, equilibrium=ramp,
                stiffness=[10 * r for r in ramp], damping=[0.3 * r for r in ramp],
                feedforward_torque=[-r for r in ramp], inertia=0.1)))
        for k, pulse_s in enumerate(PULSES_S):
            events.append((pulse_s + 0.003, pulses, StimulationCommand(
                header=Header(stamp=plant_time(CLOCK_RATE * pulse_s)),
                channels=["biceps", "triceps"], muscles=["flexor", "extensor"],
                pulse_width=[1e-4 + 1e-5 * k, 2e-4], current=[0.02, 0.01 + 1e-3 * k],
                drive=[0.1, 0.1], frequency=40.0)))
        for seconds, channel, message in sorted(events, key=lambda event: event[0]):
            writer.write(channel, serialize_message(message), START_NS + round(1e9 * seconds))
    return path


def lines(axis):
    return {line.get_label(): line for line in axis.lines}


def test_plot_of_a_bag_without_controller_outputs_has_the_four_axes(bag):
    assert [axis.get_ylabel() for axis in run_figure(bag).axes] == BASE_LABELS


def test_plot_draws_trajectory_impedance_and_stimulation_at_their_stamps(outputs_bag, tmp_path):
    figure = run_figure(outputs_bag)
    angle, _, _, torque, stiffness, stimulation, damping, current = figure.axes
    assert [axis.get_ylabel() for axis in figure.axes] == BASE_LABELS + [
        "stiffness (N·m/rad)", "pulse width (µs)", "damping (N·m·s/rad)", "current (mA)"]
    planned = lines(angle)["planned θ (joint_trajectory)"]
    assert planned.get_xdata() == pytest.approx(PLACED, abs=PLACEMENT, nan_ok=True)
    ramp = [1.0, 1.25, 1.5, np.nan, 1.0, 1.5]
    assert planned.get_ydata() == pytest.approx(ramp, nan_ok=True)
    for axis, label, scale in ((torque, "planned feedforward torque", -1), (
            stiffness, "stiffness σ", 10), (damping, "damping B", 0.3)):
        assert lines(axis)[label].get_xdata() == pytest.approx(PLACED, abs=PLACEMENT, nan_ok=True)
        assert lines(axis)[label].get_ydata() == pytest.approx(np.multiply(ramp, scale),
                                                                nan_ok=True)
    biceps = lines(stimulation)["biceps pulse width"]
    assert biceps.get_xdata() == pytest.approx(PULSES_S, abs=PLACEMENT)
    assert biceps.get_ydata() == pytest.approx(100 + 10 * np.arange(20))  # µs
    assert lines(current)["triceps current"].get_ydata() == pytest.approx(10 + np.arange(20))
    assert main(["export", str(outputs_bag), "--plot", str(tmp_path / "outputs.png")]) == 0
    assert (tmp_path / "outputs.png").stat().st_size > 20_000


def test_plot_window_keeps_the_schedule_samples_inside_it(outputs_bag):
    # the first schedule arrived at 1.5 s, before the window; its samples from 2.5 s on are drawn
    figure = run_figure(outputs_bag, start=2.5, end=6.5)
    planned = lines(figure.axes[0])["planned θ (joint_trajectory)"]
    assert planned.get_xdata() == pytest.approx([2.5, 3.0, np.nan, 6.0], abs=PLACEMENT,
                                                nan_ok=True)
    pulse_t = lines(figure.axes[5])["triceps pulse width"].get_xdata()
    assert pulse_t == pytest.approx(PULSES_S[PULSES_S >= 2.5], abs=PLACEMENT)


@pytest.fixture
def figures(monkeypatch):
    """The figures export_plot saves (saved for real as well)."""
    saved, real_save = [], plotting.save

    def keep(figure, path):
        saved.append(figure)
        real_save(figure, path)
    monkeypatch.setattr(plotting, "save", keep)
    return saved


def test_unknown_figure_extension_is_refused_before_reading_the_bag(tmp_path, capsys):
    # The bag does not exist: the format is checked first, so the message is about the format.
    for name, what in (("run.unknownext", "unknown figure format '.unknownext'"),
                       ("run", "no file extension")):
        assert main(["export", str(tmp_path / "no_bag"), "--plot", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err
        assert f"--plot {tmp_path / name}: {what}; give one of " in err and ".png" in err
        assert err.count("\n") == 1


def test_plot_into_a_missing_folder_creates_it(bag, tmp_path, capsys):
    target = tmp_path / "figures" / "of" / "run.pdf"
    assert main(["export", str(bag), "--plot", str(target)]) == 0
    assert target.stat().st_size > 5_000 and f"wrote {target}" in capsys.readouterr().out


def test_plot_window_and_labelled_arrivals(bag, tmp_path, figures):
    export_plot(bag, tmp_path / "all.png")
    export_plot(bag, tmp_path / "window.png", start=3.0, end=8.0)
    whole, window = figures
    assert [text.get_text() for text in whole.axes[0].texts] == ["program 1", "program 2",
                                                                 "program 3"]
    assert "program arrival" in whole.axes[0].get_legend_handles_labels()[1]
    t = window.axes[0].lines[0].get_xdata()
    assert t.min() >= 3.0 and t.max() <= 8.0 and len(t) == 5 * RATE_HZ + 1
    assert window.axes[3].get_xlim() == pytest.approx((3.0, 8.0))
    # numbered from the bag's start, as replay --offline numbers them
    assert [text.get_text() for text in window.axes[0].texts] == ["program 2", "program 3"]
    assert "between 3 s and 8 s" in window._suptitle.get_text()


@pytest.mark.parametrize("argv, text", [
    (["--from", "5", "--to", "2"], "--to 2 s must be after --from 5 s"),
    (["--from", "60"], "the plot window starts at 60 s, after the end of run (10.0 s"),
])
def test_bad_plot_windows_are_sentences(bag, tmp_path, capsys, argv, text):
    assert main(["export", str(bag), "--plot", str(tmp_path / "w.png"), *argv]) == 2
    assert text in capsys.readouterr().err
    assert not (tmp_path / "w.png").exists()


def test_window_needs_a_plot_and_no_negative_start(bag, tmp_path, capsys):
    assert main(["export", str(bag), "--csv", str(tmp_path), "--to", "3"]) == 2
    assert "--from/--to choose the window of --plot" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit:
        main(["export", str(bag), "--plot", str(tmp_path / "w.png"), "--from", "-1"])
    assert exit.value.code == 2 and "argument --from: must be zero or positive" in (
        capsys.readouterr().err)


def test_long_exports_report_progress(bag, tmp_path):
    lines = []
    export_plot(bag, tmp_path / "p.png", progress=lines.append, every=200)
    joint_states = int(LENGTH_S * RATE_HZ) + 1
    assert len(lines) == (joint_states + len(ARRIVALS_S)) // 200
    assert lines[0].startswith("200 messages, at ") and lines[0].endswith(" s of 10 s")
    lines.clear()
    export_csv(bag, tmp_path / "csv", progress=lines.append, every=200)
    assert lines and f"({JOINT_STATES_TOPIC})" in lines[0]


@pytest.mark.parametrize("argv, text", [
    (["--offline", "--rate", "3"], "--rate: only for live republishing; --offline re-executes"),
    (["--offline", "--loop", "--delay", "1"], "--loop and --delay: only for live republishing"),
    (["--tolerance", "1e-3"], "--tolerance: only with --offline"),
])
def test_replay_refuses_options_of_the_other_mode(tmp_path, capsys, argv, text):
    assert main(["replay", str(tmp_path / "no_bag"), *argv]) == 2
    assert text in capsys.readouterr().err


@pytest.mark.parametrize("argv, text", [
    (["--offline", "--tolerance", "-1"], "argument --tolerance: must be zero or positive, got -1"),
    (["--rate", "0"], "argument --rate: must be positive, got 0"),
    (["--delay", "nan"], "argument --delay: not a finite number"),
])
def test_replay_numbers_are_checked_by_argparse(tmp_path, capsys, argv, text):
    with pytest.raises(SystemExit) as exit:
        main(["replay", str(tmp_path / "no_bag"), *argv])
    assert exit.value.code == 2 and text in capsys.readouterr().err


def _cut_short(tmp_path):
    """A bag as a writer killed mid-chunk leaves it: metadata.yaml counting every message (766
    joint states), the .mcap file ending inside a chunk (no summary)."""
    path = tmp_path / "cut"
    with BagWriter(path, chunk_size=4096) as writer:
        joints = writer.add_topic(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState")
        for k in range(766):
            writer.write(joints, serialize_message(JointState(
                name=[JOINT_NAME], position=[0.01 * k], velocity=[0.5], effort=[0.0])),
                START_NS + k * 5_000_000)
    mcap = next(path.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    return path


def test_every_command_that_reads_a_damaged_bag_says_so(bag, tmp_path, capsys):
    cut = _cut_short(tmp_path)
    assert main(["export", str(cut), "--csv", str(tmp_path / "csv")]) == 1
    err = capsys.readouterr().err
    assert "warning:" in err and "was cut short" in err and "reindex" in err
    import re
    held = int(re.search(r"metadata.yaml counts 766 messages, the file holds (\d+)", err).group(1))
    assert 0 < held < 766
    assert main(["export", str(cut), "--plot", str(tmp_path / "cut.png")]) == 1
    assert "was cut short" in capsys.readouterr().err
    assert main(["export", str(bag), "--csv", str(tmp_path / "whole")]) == 0
    assert "warning" not in capsys.readouterr().err


def test_a_garbage_metadata_file_is_one_sentence(bag, tmp_path, capsys):
    import shutil
    copy = tmp_path / "garbage"
    shutil.copytree(bag, copy)
    (copy / "metadata.yaml").write_text("just some text\n")
    assert main(["export", str(copy), "--csv", str(tmp_path / "csv")]) == 2
    err = capsys.readouterr().err
    assert "is not rosbag2 metadata" in err and err.count("\n") == 1
