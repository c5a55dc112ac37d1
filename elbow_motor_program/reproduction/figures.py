"""The paper's Figs. 2-7 drawn from the computed :class:`~elbow_motor_program.reproduction.reproduce.Results`
in the paper's panel layouts (matplotlib Figures through :mod:`elbow_motor_program.plotting`)."""

import math

from elbow_motor_program.core.planning import scaling
from elbow_motor_program.core.planning.scaling import scaling_error
from elbow_motor_program.reproduction.claims import FIG5_SHOWN

def _curves(axis, programs, labels, draw):
    """Draw ``draw(program)`` -> [(x, y, style)] for each program in one colour per program."""
    from elbow_motor_program.plotting import family_colours
    for program, label, colour in zip(programs, labels, family_colours(len(programs))):
        for index, (x, y, style) in enumerate(draw(program)):
            options = {"color": colour, "label": label if index == 0 else None, "lw": 1.2}
            if style == "step":
                axis.step(x, y, where="post", **options)
            else:
                axis.plot(x, y, style, **options)


THETA_BETA = ("θ (—), β (···) (rad)", lambda p: [(p.t, p.theta, "-"), (p.t, p.beta, ":")])
THETA = ("joint position θ (rad)", lambda p: [(p.t, p.theta, "-")])
VELOCITY = ("joint velocity (rad/s)", lambda p: [(p.t, p.theta_dot, "-")])
RI_OFFSET = ("r (β − θ) (-)", lambda p: [(p.t, p.parameters.r_f * (p.beta - p.theta), "-")])
STIFFNESS = ("joint stiffness σ (N·m/rad)", lambda p: [(p.t, p.sigma, "-")])
INPUTS = ("u_f (—), −u_e (- -) (-)", lambda p: [(p.t, p.u_f, "-"), (p.t, -p.u_e, "--")])
EXCITATION = ("excitation N (-)", lambda p: [(p.t, p.N, "step")])


def _family_figure(title, programs, labels, panels, last=None, size=(13, 7)):
    """A 2 x 3 figure: ``panels`` (ylabel, draw), None for a panel the caller draws, in order;
    then ``last(axis)`` on the next panel if given."""
    from elbow_motor_program.plotting import panel_grid
    figure, axes = panel_grid(2, 3, title, size)
    for axis, panel in zip(axes, panels):
        if panel is not None:
            _curves(axis, programs, labels, panel[1])
            axis.set_ylabel(panel[0])
    if last is not None:
        last(axes[len(panels)])
    axes[0].legend(fontsize=7)
    return figure, axes


def _normalised(axis, reference, programs, fits, labels):
    """Normalised velocities (eqs. 16-17, each shifted by its fitted s) and the reference."""
    from elbow_motor_program.plotting import family_colours
    for program, fit, label, colour in zip(programs, fits, labels, family_colours(len(programs))):
        t, v = scaling.normalised_velocity(program, reference)
        axis.plot(t - fit.shift, v, color=colour, label=label, lw=1.2)
    axis.plot(reference.t, scaling.velocity(reference), "k", lw=2.2, alpha=0.6, label="reference")
    axis.set_xlabel("normalised time t′ − s (s)")
    axis.set_ylabel("normalised velocity V′ (rad/s)")
    axis.legend(fontsize=7)


def _values_plot(axis, x, y, xlabel, ylabel, marker="o-"):
    axis.plot(x, y, marker)
    axis.set_xlabel(xlabel)
    axis.set_ylabel(ylabel)


def draw_figures(results, directory):
    """Figs. 2-7 as PNG files in ``directory``; returns {figure number: path}."""
    from elbow_motor_program.plotting import program_figure, save
    directory.mkdir(parents=True, exist_ok=True)
    r, settings = results, results.settings
    reference = r.reference
    paths = {n: directory / f"fig{n}.png" for n in range(2, 8)}
    if r.fig7_limit:
        paths["7b"] = directory / "fig7_near_limit.png"

    save(program_figure(reference, title=(
        f"Fig. 2: 80° → 116° in {reference.request.duration:.2f} s, P_h = 1 "
        f"(J = {reference.cost:.0f})")), paths[2])

    gains = [p.parameters.r_f for p in r.ri_sweep]
    figure, _ = _family_figure(
        "Fig. 3: RI gain r = r_f = r_e, 80° → 116° in 0.22 s, P_h = 1",
        r.ri_sweep, [f"r = {g:g} 1/rad" for g in gains],
        [THETA_BETA, VELOCITY, RI_OFFSET, INPUTS, EXCITATION],
        lambda axis: _values_plot(axis, gains, [p.cost for p in r.ri_sweep],
                                  "RI gain r (1/rad)", "cost J"))
    save(figure, paths[3])

    heights = [p.request.p_h for p in r.ph_sweep]
    figure, _ = _family_figure(
        f"Fig. 4: pulse height P_h, 80° → 116° in {settings.slow_duration:g} s",
        r.ph_sweep, [f"P_h = {h:g}" for h in heights],
        [THETA_BETA, VELOCITY, STIFFNESS, INPUTS, EXCITATION],
        lambda axis: _values_plot(axis, heights, [p.cost for p in r.ph_sweep],
                                  "pulse height P_h (-)", "cost J"))
    save(figure, paths[4])

    from elbow_motor_program.plotting import panel_grid
    figure, (literal, left, right) = panel_grid(1, 3, (
        "Fig. 5: Fig. 4's movements normalised by eqs. (16)-(17) against Fig. 2"), (17, 4.5))
    shown = [p for p in r.ph_sweep if p.request.p_h in FIG5_SHOWN] or r.ph_sweep
    labels = [f"P_h = {p.request.p_h:g}" for p in shown]
    _normalised(literal, reference, shown, [scaling_error(p, reference, align=False)
                                            for p in shown], labels)
    literal.set_title("A (as the paper): literal eqs. (16)-(17), from t = 0", fontsize=9)
    literal.set_xlabel("normalised time t′ (s)")
    _normalised(left, reference, shown, [scaling_error(p, reference) for p in shown], labels)
    left.set_title("A′ (ours): each moved by its fitted shift s", fontsize=9)
    _values_plot(right, heights, [scaling_error(p, reference).error for p in r.ph_sweep],
                 "pulse height P_h (-)", "scaling error E (-)")
    right.plot(heights, [scaling_error(p, reference, align=False).error for p in r.ph_sweep],
               "s--", color="grey", label="literal (s = 0)")
    right.set_yscale("log")
    right.set_title("B (ours): E against P_h, shifted (—) and literal (- -)", fontsize=9)
    tuned = [(r.fig5, f"tuned (literal), {settings.intervals} intervals"),
             (r.fig5_shifted, f"tuned (shifted), {settings.intervals} intervals")]
    if r.fig5_check:
        tuned.append((r.fig5_check, f"tuned (literal), {settings.check_intervals} intervals"))
    for (scaled, label), marker in zip(tuned, ("r*", "k^", "bs")):
        right.plot(scaled.program.request.p_h, scaled.fit.error, marker, ms=9, label=label)
    right.legend(fontsize=7)
    save(figure, paths[5])

    for number, family, labels, title in (
            (6, r.fig6, [f"t_f = {s.program.request.duration:.2f} s, P_h = "
                         f"{s.program.request.p_h:.2f}" for s in r.fig6],
             "Fig. 6: 36°, P_h tuned so that the velocity scales with Fig. 2's"),
            (7, r.fig7, [f"{math.degrees(scaling.amplitude(s.program)):.0f}°, t_f = "
                         f"{s.program.request.duration:.3f} s" for s in r.fig7],
             f"Fig. 7: P_h = {settings.fig7_pulse_height:g}, t_f tuned so that the velocity "
             "scales with Fig. 2's"),
            ("7b", r.fig7_limit, [f"{math.degrees(scaling.amplitude(s.program)):.0f}°, t_f = "
                                  f"{s.program.request.duration:.3f} s" for s in r.fig7_limit],
             f"Fig. 7 near the feasibility limit: P_h = {settings.fig7_pulse_height:g}, t_f = "
             f"{settings.near_limit:g} times each amplitude's limit")):
        if not family:
            continue
        programs = [s.program for s in family]
        figure, axes = _family_figure(title, programs, labels,
                                      [THETA, VELOCITY, None, STIFFNESS, INPUTS, EXCITATION])
        _normalised(axes[2], reference, programs,
                    [scaling_error(p, reference, align=False) for p in programs], labels)
        axes[2].set_xlabel("normalised time t′ (s), literal eqs. (16)-(17)")
        save(figure, paths[number])
    return paths



