"""``elbow-motor-program identify FILE.csv``: a lab's recording of time and angle (no commands)
fitted as the model's optimal program. Validated on synthetic recordings planned with known
non-default parameters plus 0.2 deg of noise, written as CSV files and read back through the
CLI; bad files refused with one sentence and exit code 2."""

import json
import math

import numpy as np
import pytest

from elbow_motor_program.apps.cli import main
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.recording.identify_csv import (identify_csv, planned_recording,
                                                        read_angle_csv, write_csv)

D = math.radians
#: The synthetic subject: stronger muscles than Table 1, a slower pulse (P_h 0.6), 40 deg.
TRUTH = ModelParameters(kappa_f=320.0, kappa_e=320.0)
REQUEST = MovementRequest(D(70.0), D(110.0), 0.6, 0.4)
ONSET = 0.25
NOISE = D(0.2)
#: The stated bounds of the recovery: the planner's pulses start on grid nodes (one node =
#: duration / 100 intervals = 4 ms), and fits one node apart are equally good within the noise.
ONSET_WITHIN = 2 * REQUEST.duration / 100  # s
DURATION_WITHIN = 0.03  # relative
POSTURE_WITHIN = D(0.1)


@pytest.fixture(scope="module")
def recording():
    return planned_recording(REQUEST, TRUTH, onset=ONSET, noise=NOISE, seed=1)


def test_the_cli_recovers_the_window_and_postures_and_ignores_emg(recording, tmp_path, capsys):
    rng = np.random.default_rng(3)
    path = write_csv(recording, tmp_path / "subject.csv", degrees=True,
                     extra={"emg_biceps": rng.random(len(recording.time)),
                            "emg_triceps": rng.random(len(recording.time))})
    code = main(["identify", str(path), "--ph", "0.6", "--param", "kappa_f=320",
                 "--param", "kappa_e=320", "--bootstrap", "100", "--out", str(tmp_path / "fit")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "ignored: emg_biceps, emg_triceps" in out
    fit = json.loads((tmp_path / "fit" / "fit.json").read_text())["parameters"]
    assert fit["onset"]["value"] == pytest.approx(ONSET, abs=ONSET_WITHIN), out
    assert fit["duration"]["value"] == pytest.approx(REQUEST.duration, rel=DURATION_WITHIN), out
    assert fit["p0"]["value"] == pytest.approx(REQUEST.p0, abs=POSTURE_WITHIN), out
    assert fit["pf"]["value"] == pytest.approx(REQUEST.pf, abs=POSTURE_WITHIN), out
    for name in ("onset", "duration", "p0", "pf"):
        line = next(row for row in out.splitlines() if row.strip().startswith(name))
        assert "+-" in line and fit[name]["std"] > 0, line
    p0_line = next(row for row in out.splitlines() if row.strip().startswith("p0"))
    assert "deg" in p0_line and 69.5 < float(p0_line.split()[1]) < 70.5  # printed in degrees


def test_kappa_and_inertia_together_are_reported_not_identifiable(recording):
    result = identify_csv(recording, fit=("onset", "duration", "p0", "pf", "kappa", "inertia"),
                          given={"p_h": 0.6}, replicates=50, profile_onset=False)
    assert result.singular_ratio < 1e-3
    note = next(note for note in result.notes if note.startswith("not identifiable"))
    assert "kappa" in note and "inertia" in note, result.notes
    assert math.isinf(result.std_of("kappa")) and math.isinf(result.std_of("inertia"))
    # what the data do determine is still fitted
    assert result.value("pf") == pytest.approx(REQUEST.pf, abs=POSTURE_WITHIN)


def _csv(path, text):
    path.write_text(text)
    return path


GOOD_ROWS = "".join(f"{k * 0.01:.2f},{70 + 40 * min(max(k - 10, 0) / 20, 1):.3f}\n"
                    for k in range(40))

BAD_FILES = {
    "no angle column": ("time,elbow\n" + GOOD_ROWS, "has no column an angle"),
    "no time column": ("t,angle_deg\n" + GOOD_ROWS, "has no column time"),
    "both angle columns": ("time,angle,angle_deg\n" + GOOD_ROWS.replace("\n", ",1\n"),
                           "has both angle and angle_deg"),
    "time not increasing": ("time,angle_deg\n" + GOOD_ROWS.replace("0.05,", "0.03,", 1),
                            "time is not increasing at row 7"),
    "too few samples": ("time,angle_deg\n" + "".join(GOOD_ROWS.splitlines(True)[:12]),
                        "holds 12 samples; at least 20"),
    "NaN": ("time,angle_deg\n" + GOOD_ROWS.replace("0.05,70.000", "0.05,nan"),
            "row 7, column angle_deg is 'nan', not a finite number"),
    "empty cell": ("time,angle_deg\n" + GOOD_ROWS.replace("0.05,70.000", "0.05,"),
                   "row 7, column angle_deg is empty"),
    "outside the joint range": ("time,angle_deg\n" + GOOD_ROWS.replace("0.00,70.000", "0.00,-5"),
                                "angle_deg = -5 deg is outside the model's joint range"),
    "no movement": ("time,angle_deg\n" + "".join(f"{k * 0.01:.2f},70\n" for k in range(40)),
                    "no movement to fit"),
}


@pytest.mark.parametrize("case", BAD_FILES, ids=BAD_FILES)
def test_a_bad_file_is_refused_with_one_sentence(case, tmp_path, capsys):
    text, expected = BAD_FILES[case]
    path = _csv(tmp_path / "bad.csv", text)
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and len(err.splitlines()) == 1, err


def test_bag_and_csv_options_are_not_mixed(tmp_path, capsys):
    path = _csv(tmp_path / "run.csv", "time,angle_deg\n" + GOOD_ROWS)
    assert main(["identify", str(path), "--no-torque"]) == 2
    assert "--no-torque: only for a bag" in capsys.readouterr().err
    assert main(["identify", str(path), "--fit", "onset,stiffness"]) == 2
    assert "'stiffness' is not a parameter the fit offers" in capsys.readouterr().err
    assert main(["identify", str(tmp_path / "no_bag"), "--ph", "0.5"]) == 2
    assert "--ph: only for a CSV file" in capsys.readouterr().err


def test_degrees_are_converted_on_reading_only(recording, tmp_path):
    degrees = read_angle_csv(write_csv(recording, tmp_path / "deg.csv", degrees=True))
    radians = read_angle_csv(write_csv(recording, tmp_path / "rad.csv", degrees=False))
    assert degrees.angle_column == "angle_deg" and radians.angle_column == "angle"
    np.testing.assert_allclose(degrees.theta, recording.theta, atol=D(1e-6))
    np.testing.assert_allclose(radians.theta, recording.theta, atol=1e-6)
