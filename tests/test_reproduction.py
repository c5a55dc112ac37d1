"""The reproduction of Figs. 2-7 (the QUICK set): its files, and the paper's claims in numbers.

The claims are asserted on the computed movements directly (not through the report's verdicts),
so a change that breaks the science fails here.
"""

import math
import os
from pathlib import Path
import re
import subprocess
import sys

import numpy as np
import pytest

from elbow_motor_program.core.planning import scaling

from elbow_motor_program.reproduction import analysis
from elbow_motor_program.reproduction import claims as claims_module
from elbow_motor_program.reproduction import report as report_module
from elbow_motor_program.reproduction import reproduce
from elbow_motor_program.apps.cli import build_parser

D = math.radians


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduction")
    results, found, total = reproduce.reproduce(out, reproduce.QUICK)
    return out, results, found, total


@pytest.fixture(scope="module")
def results(run):
    return run[1]


def increasing(values):
    return bool(np.all(np.diff(values) > 0))


def test_report_and_figures_are_written(run):
    out, results, found, total = run
    report = (out / "reproduction.md").read_text()
    for number in range(2, 8):
        figure = out / "figures" / f"fig{number}.png"
        assert figure.stat().st_size > 20_000
        assert f"![Fig. {number}](figures/fig{number}.png)" in report
    for claim in found:
        assert claim.paper.replace("|", "\\|") in report
    assert f"{results.solves} solves" in report
    assert re.search(r"total \d+\.\d s \((within|OVER) the 60 s target\)", report), \
        "the wall time is measured and reported (not asserted: make reproduce reports it)"
    assert results.solves > 50
    assert {claim.verdict for claim in found} <= set(claims_module.VERDICTS)
    claim_sections = [part for part in report.split("\n## ") if part.startswith("Fig. ")]
    for row in (line for part in claim_sections for line in part.splitlines()
                if line.startswith("| ") and "---" not in line):
        assert len(re.findall(r"(?<!\\)\|", row)) == 5, f"a table row with stray pipes: {row}"


def test_every_program_succeeded_and_verifies(results):
    summary = reproduce.verification_summary(results)
    assert summary.ok and summary.worst_error_deg < 0.1 and summary.programs > 20


@pytest.mark.parametrize("shortest, verdict", [
    (0.2030, reproduce.CONFIRMED), (0.18, reproduce.CONFIRMED), (0.25, reproduce.CONFIRMED),
    (0.17, reproduce.PARTLY), (0.28, reproduce.PARTLY),
    (0.12, reproduce.NOT_CONFIRMED), (0.4, reproduce.NOT_CONFIRMED),
])
def test_the_fastest_movement_verdict_follows_the_measured_limit(shortest, verdict):
    assert claims_module.fastest_movement_verdict(shortest) == verdict


def test_the_fastest_movement_claim_is_judged_on_the_measurement(run):
    out, results, found, _ = run
    claim = next(c for c in found if c.paper.startswith("The fastest 36° movement"))
    assert claim.verdict == claims_module.fastest_movement_verdict(results.shortest.duration)
    assert "Confirmed if 0.18 s <= shortest <= 0.25 s" in claim.ours


def test_plotting_neither_selects_a_backend_nor_uses_pyplot(tmp_path):
    """A notebook's backend is left alone: the figures are pyplot-free Figures."""
    script = (
        "import sys, matplotlib\n"
        "def refuse(*args, **kwargs): raise AssertionError('matplotlib.use called')\n"
        "matplotlib.use = refuse\n"
        "from elbow_motor_program import plotting\n"
        "figure, axes = plotting.panel_grid(1, 2, 'test')\n"
        "axes[0].plot([0, 1], [0, 1], color=plotting.family_colours(2)[0])\n"
        f"plotting.save(figure, {str(tmp_path / 'grid.png')!r})\n"
        "figure, axes = plotting.subplots(2, 1, figsize=(4, 4), sharex=True)\n"
        f"plotting.save(figure, {str(tmp_path / 'stacked.png')!r})\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n")
    environment = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    done = subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "grid.png").stat().st_size > 5_000 and (tmp_path / "stacked.png").exists()


def test_fig2_fast_movement(results):
    ref = results.reference
    assert ref.request == scaling.REFERENCE
    assert analysis.bell_shaped(ref)
    acceleration, deceleration = analysis.phase_durations(ref)
    assert acceleration < deceleration
    assert ref.torque.max() > 3 * -ref.torque.min() > 0
    bounds = " ".join(ref.solver.active_bounds)
    assert "beta leads theta by the maximum" in bounds and "beta lags theta by the maximum" in bounds
    assert analysis.triphasic_bursts(ref) is not None and analysis.pulses(ref) == 3
    assert ref.sigma.max() > 3 * ref.sigma[0]
    assert 0.2 < results.shortest.infeasible < results.shortest.duration < 0.205
    slow = results.ph_sweep[0]
    assert slow.request.p_h == 1.0 and analysis.beta_overshoot(slow) < analysis.beta_overshoot(ref)


def test_fig3_ri_gain(results):
    sweep = results.ri_sweep
    gains = [p.parameters.r_f for p in sweep]
    assert gains == sorted(gains)
    assert not increasing([p.cost for p in sweep]) and increasing([-p.cost for p in sweep])
    base = sweep[gains.index(1.0)]
    for gain, program in zip(gains, sweep):
        assert np.degrees(np.max(np.abs(program.theta - base.theta))) < 2.0
        drift = gain * (program.beta - program.theta) - (base.beta - base.theta)
        assert np.max(np.abs(drift)) < 0.2, "r (beta - theta) nearly invariant"
    assert increasing([-np.max(np.abs(p.beta - p.theta)) for p in sweep]), "excursion ~ 1/r"


def test_fig4_pulse_height(results):
    sweep = sorted(results.ph_sweep, key=lambda p: p.request.p_h)
    assert all(analysis.triphasic_bursts(p) and analysis.bell_shaped(p) and analysis.pulses(p) == 3
               for p in sweep)
    assert increasing([-p.cost for p in sweep]), "J falls as P_h rises"
    assert increasing([p.sigma.max() for p in sweep])
    assert increasing([analysis.peak_acceleration(p) for p in sweep])
    assert increasing([analysis.agonist_inputs(p)[0].max() for p in sweep])
    assert analysis.co_contraction(sweep[-1]) > 1.5 * analysis.co_contraction(sweep[0])
    pulse_times = [analysis.pulse_time(p) for p in sweep]
    assert np.all(np.diff(pulse_times) <= 0) and pulse_times[0] > 2 * pulse_times[-1]


def test_fig5_best_scaling_pulse_height(results):
    ref, sweep = results.reference, results.ph_sweep
    errors = {p.request.p_h: scaling.scaling_error(p, ref).error for p in sweep}
    shifted = results.fig5_shifted
    assert 0.3 <= shifted.program.request.p_h <= 0.5, "paper: about 0.3; ours (shifted): about 0.4"
    assert shifted.fit.error < min(errors[1.0], errors[0.2])
    parts = [analysis.phase_errors(p, ref, scaling.scaling_error(p, ref)) for p in sweep]
    assert np.ptp([a for a, _ in parts]) > 2 * np.ptp([d for _, d in parts]), \
        "shifted: deceleration phases line up; the differences are in the acceleration phase"
    # The literal eqs. (16)-(17), from t = 0, against our quiet starts: the best P_h runs to the
    # bottom of the range, and the rising edge turns clockwise (flatter) as P_h falls.
    literal = {p.request.p_h: scaling.scaling_error(p, ref, align=False).error for p in sweep}
    assert min(literal, key=literal.get) == min(literal)
    assert results.fig5.program.request.p_h < 0.25 and results.fig5.fit.shift == 0.0
    slopes = [analysis.rising_slope(p, ref) for p in sweep]  # P_h descending
    assert slopes[0] > 1.0 > slopes[-1] and increasing(slopes[::-1]), "clockwise as P_h falls"


def test_fig6_pulse_height_tuned_per_duration(results):
    programs = [s.program for s in results.fig6_shifted]
    heights = [p.request.p_h for p in programs]
    assert heights[0] == 1.0 and increasing([-h for h in heights])
    literal = [scaling.scaling_error(s.program, results.reference, align=False).error
               for s in results.fig6]
    assert max(literal) > claims_module.WELL_SCALED, "literally, the quiet start is not scaled away"
    for scaled, untuned in zip(results.fig6_shifted, results.fast_sweep):
        assert scaled.fit.error <= scaling.scaling_error(untuned, results.reference).error + 1e-9
        assert scaled.fit.error < 0.03
    assert increasing([-analysis.agonist_inputs(p)[0].max() for p in programs]), \
        "agonist activation grows with speed"
    assert increasing([-scaling.peak_velocity(p) for p in programs])
    assert all(analysis.triphasic_bursts(p) for p in programs)


def test_fig7_duration_tuned_per_amplitude(results):
    programs = [s.program for s in results.fig7_shifted]
    durations = [p.request.duration for p in programs]
    assert [round(math.degrees(scaling.amplitude(p))) for p in programs] == [24, 48, 72]
    assert all(s.fit.error < 0.03 for s in results.fig7_shifted)
    # Exact amplitude scaling: the same tuned duration until (10) is active (72 deg), then longer.
    assert abs(durations[0] - durations[1]) < 0.015
    assert durations[2] > durations[1] + 0.02
    assert any(s.startswith("beta leads") for s in programs[2].solver.active_bounds)
    accelerations = [analysis.peak_acceleration(p) for p in programs]
    assert accelerations[1] / accelerations[0] == pytest.approx(2.0, rel=0.1), \
        "not the same initial acceleration: it scales with the distance"
    assert increasing([analysis.agonist_inputs(p)[0].max() for p in programs])


def test_amplitude_scaling_pair(results):
    small, large = results.scaling_pair
    assert np.max(np.abs(large.N - small.N)) < 1e-4
    assert large.cost == pytest.approx(4 * small.cost, rel=1e-6)


#: The committed report, generated by ``make reproduce`` from the full set.
COMMITTED = Path(__file__).resolve().parent.parent / "docs" / "reproduction.md"


def test_the_report_reads_back_to_its_verdicts(run):
    out, _, found, _ = run
    text = (out / "reproduction.md").read_text()
    assert report_module.read_verdicts(text) == {c.key: c.verdict for c in found}


def test_the_committed_report_agrees_with_the_recomputed_verdicts(run):
    """The quick set recomputes every claim; the committed report (the full set) must give each
    the same verdict, except the claims the quick set cannot decide alike (named, with why)."""
    found = run[2]
    committed = report_module.read_verdicts(COMMITTED.read_text())
    quick = {c.key: c.verdict for c in found}
    assert set(quick) == set(committed), "the same claims: regenerate with make reproduce"
    differing = {key: (quick[key], committed[key]) for key in quick
                 if quick[key] != committed[key] and key not in reproduce.QUICK_UNDECIDED}
    assert not differing, f"the committed report is stale: {differing}; run make reproduce"


def test_every_difference_is_explained(run):
    found = run[2]
    assert all(c.why for c in found if c.verdict != reproduce.CONFIRMED)


def test_fig7_near_the_limit_holds_the_papers_claims(results):
    """Where (10) and (11) saturate, the same initial acceleration, longer durations and longer
    pulses for longer distances (claims 33-35), and the triphasic pattern for every amplitude."""
    programs = [x.program for x in results.fig7_limit]
    assert all(p.success for p in programs)
    accelerations = [analysis.initial_acceleration(p) for p in programs]
    assert max(accelerations) <= claims_module.SAME_RATE * min(accelerations)
    assert np.all(np.diff([p.request.duration for p in programs]) > claims_module.DURATION_STEP)
    assert increasing([analysis.pulse_time(p) for p in programs])
    assert all(analysis.triphasic_bursts(p) for p in programs)
    tuned = [analysis.initial_acceleration(s.program) for s in results.fig7_shifted]
    assert max(tuned) > 2 * min(tuned), "tuned (no saturation): it scales with the distance"


def test_viscosity_makes_the_torque_imbalance_not_the_velocity_asymmetry(results):
    """Sects. 4.1 and 5 attribute both to joint viscosity: with B = 0 the velocity asymmetry
    grows in every movement tried, the torque imbalance falls."""
    assert len(results.viscosity) == 3
    for with_b, without_b in results.viscosity:
        assert with_b.success and without_b.success
        assert without_b.parameters.viscosity_ratio == 0.0
        (a1, d1), (a0, d0) = (analysis.phase_durations(p) for p in (with_b, without_b))
        assert d1 > a1 and (d0 - a0) / (d0 + a0) > (d1 - a1) / (d1 + a1)
        imbalance = [p.torque.max() / -p.torque.min() - 1 for p in (with_b, without_b)]
        assert imbalance[1] < 0.5 * imbalance[0]


def test_claims_on_a_family_that_is_not_well_scaled_are_not_counted(run):
    found = run[2]
    near = [c for c in found if c.figure == "Fig. 7, near the limit"]
    assert near and all(c.verdict == claims_module.NOT_COUNTED for c in near)
    assert all(c.why.startswith("Not counted: the paper states it of well-scaled") for c in near)
    # Each claim graded on the literal measure carries the shifted one beside it.
    fig5 = [c for c in found if c.figure == "Fig. 5" and "scales best" in c.paper]
    assert fig5 and all(c.extension and c.extension_verdict in claims_module.VERDICTS
                        for c in fig5)


def test_stiffness_is_low_where_beta_varies_most(results):
    for program in [results.reference] + results.ph_sweep:
        assert analysis.stiffness_against_beta_rate(program) <= claims_module.STIFFNESS_CORRELATION


def test_the_literal_normalisation_is_dominated_by_the_quiet_start(results):
    ref = results.reference
    for program in results.ph_sweep:
        literal = scaling.scaling_error(program, ref, align=False).error
        assert literal > 3 * scaling.scaling_error(program, ref).error


@pytest.mark.parametrize("slopes, verdict", [
    ((0.8, 0.9, 1.1, 1.3), reproduce.CONFIRMED),      # steeper as P_h falls, about the reference
    ((1.05, 1.1, 1.2, 1.3), reproduce.PARTLY),        # counterclockwise, but all steeper
    ((0.7, 0.9, 0.85, 1.1, 1.3), reproduce.PARTLY),   # straddles, rank correlation 0.9
    ((1.3, 1.1, 0.9, 0.8), reproduce.NOT_CONFIRMED),  # flatter as P_h falls: clockwise
])
def test_the_rotation_verdict(slopes, verdict):
    heights = [1.0, 0.8, 0.6, 0.3, 0.2][-len(slopes):]
    assert claims_module._rotation(heights, slopes)[0] == verdict


def test_cli_registers_the_reproduce_command(tmp_path):
    args = build_parser().parse_args(["reproduce", "--out", str(tmp_path), "--quick"])
    assert args.command == "reproduce" and args.out == Path(tmp_path) and args.quick
