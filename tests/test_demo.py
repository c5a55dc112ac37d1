"""`make demo` end to end: three installed executables as processes, a client, the summary."""

import json

from elbow_motor_program.apps import demo


def test_full_chain_demo(ros_context, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_context.get_domain_id()))
    assert demo.main(["--out", str(tmp_path)]) == 0
    run = next(tmp_path.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert abs(summary["executed_final_deg"] - 116.0) < 0.5
    assert summary["tracking_rms_deg"] < 0.5
    assert abs(summary["executed_peak_velocity_rad_s"] - summary["planned_peak_velocity_rad_s"]) < 0.2
    assert summary["exit_codes"] == {name: 0 for name in demo.EXECUTABLES}
    assert len(summary["bags"]) == 1
    assert (run / "planned_vs_executed.png").stat().st_size > 10_000
    assert (run / "recorded_run.png").stat().st_size > 10_000  # the bag with the controller outputs
    assert "tracking RMS" in capsys.readouterr().out
