"""``export`` and ``replay`` as a user meets them: refused options, figure files, plot windows,
labelled program arrivals, progress lines (bags written with the real BagWriter)."""

import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from elbow_motor_program import plotting
from elbow_motor_program.apps.cli import main
from elbow_motor_program.core.names import JOINT_NAME, JOINT_STATES_TOPIC, PROGRAM_TOPIC
from elbow_motor_program.recording.bag import BagWriter
from elbow_motor_program.recording.export import export_csv, export_plot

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
