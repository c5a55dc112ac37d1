"""Figures in the paper's layouts.

Figures are built on :class:`matplotlib.figure.Figure`, not pyplot: no backend is selected or
switched (a notebook keeps its own), no global figure state is kept, and :func:`save` renders
through the file format's own canvas, so no screen is needed.
"""

from math import degrees
from pathlib import Path

import matplotlib
from matplotlib.figure import Figure
import numpy as np

from elbow_motor_program.core.errors import InvalidInputError


def subplots(nrows=1, ncols=1, *, figsize=None, constrained_layout=True, **kwargs):
    """Like ``pyplot.subplots`` but without pyplot: a new Figure and its axes (``kwargs`` go to
    :meth:`Figure.subplots`, e.g. ``sharex``, ``squeeze``); returns (figure, axes)."""
    figure = Figure(figsize=figsize, layout="constrained" if constrained_layout else None)
    return figure, figure.subplots(nrows, ncols, **kwargs)


#: Unit of the cost J of eq. (1), the integral of sigma * beta_dot^2.
COST_UNIT = "N·m·rad/s"


def degrees_axis(axis, unit="deg"):
    """A right-hand y axis in degrees (``unit`` "deg" or "deg/s") for an axis in radians."""
    secondary = axis.secondary_yaxis("right", functions=(np.degrees, np.radians))
    secondary.set_ylabel(f"({unit})")
    return secondary


def failure_reason(program):
    """Why ``program`` failed, in a few words (for figure banners)."""
    if not program.solver.converged:
        return f"IPOPT ended with {program.solver.status}"
    return "the independent re-simulation does not follow the plan"


def program_figure(program, title=None):
    """The six panels of the paper's Fig. 2 for one MotorProgram; returns the Figure. A failed
    program (the solver's last iterate, not a motor program) is drawn dashed under a red
    FAILED banner."""
    figure, axes = subplots(2, 3, figsize=(13, 7))
    t = program.t
    (a, b, c), (d, e, f) = axes
    failed = not program.success
    solid, dashed, dotted = ("--", "--", ":") if failed else ("-", "--", ":")
    a.plot(t, program.theta, solid, label="joint position θ")
    a.plot(t, program.beta, dotted, label="equilibrium β")
    a.set_ylabel("joint position (rad)")
    degrees_axis(a)
    b.plot(t, program.theta_dot, solid)
    b.set_ylabel("joint velocity (rad/s)")
    degrees_axis(b, "deg/s")
    c.plot(t, program.torque, solid)
    c.set_ylabel("joint torque (N·m)")
    d.plot(t, program.sigma, solid, label="joint stiffness σ")
    d.plot(t, program.K_f, dashed, label="flexor K_f")
    d.plot(t, program.K_e, dotted, label="extensor K_e")
    d.set_ylabel("stiffness (N·m/rad)")
    e.plot(t, program.u_f, solid, label="flexor u_f")
    e.plot(t, -program.u_e, dashed, label="extensor −u_e")
    e.set_ylabel("muscle inputs (-)")
    f.step(t, program.N, where="post", linestyle=solid)
    f.set_ylabel("excitation pulse N (-)")
    for letter, axis in zip("ABCDEF", axes.ravel()):
        axis.set_xlabel("time (s)")
        axis.set_title(letter, loc="left", fontweight="bold")
        axis.grid(alpha=0.3)
        if axis.get_legend_handles_labels()[0]:
            axis.legend(fontsize=8)
    request = program.request
    text = title or (
        f"{degrees(request.p0):.0f}° → {degrees(request.pf):.0f}°, P_h = {request.p_h:g}, "
        f"t_f = {request.duration:.3f} s, J = {program.cost:.4g} {COST_UNIT}")
    if failed:
        figure.suptitle(f"FAILED: {failure_reason(program)}: the last iterate, not a motor "
                        f"program (dashed)\n{text}", color="red", fontweight="bold")
        for axis in axes.ravel():
            axis.set_facecolor("#fff0f0")
    else:
        figure.suptitle(text)
    return figure


def figure_format(path):
    """The file format of a figure path (its suffix), if matplotlib can write it; else an
    InvalidInputError naming the path and the formats."""
    formats = Figure().canvas.get_supported_filetypes()
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in formats:
        what = f"unknown figure format '.{suffix}'" if suffix else "no file extension"
        raise InvalidInputError(f"{path}: {what}; give one of "
                                + ", ".join(f".{name}" for name in sorted(formats)))
    return suffix


def save(figure, path):
    """Write ``figure`` to ``path`` (PNG, PDF, SVG, ... by its suffix) at 110 dpi; the folder
    is created if missing."""
    figure_format(path)
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InvalidInputError(f"cannot create the folder of {path}: {error.strerror}") from None
    figure.savefig(path, dpi=110)


def panel_grid(rows, columns, title, size=(13, 7)):
    """A figure of panels lettered A, B, ... as in the paper, time on every x axis (relabel
    where not); returns the figure and the flat list of axes."""
    figure, axes = subplots(rows, columns, figsize=size, squeeze=False)
    axes = list(axes.ravel())
    for letter, axis in zip("ABCDEFGHIJKL", axes):
        axis.set_title(letter, loc="left", fontweight="bold")
        axis.set_xlabel("time (s)")
        axis.grid(alpha=0.3)
    figure.suptitle(title)
    return figure, axes


def family_colours(count):
    """``count`` colours for a family of curves (one per parameter value)."""
    return matplotlib.colormaps["viridis"]([0.9 * i / max(count - 1, 1) for i in range(count)])


def stimulation_figure(planned_t, planned_drives, schedule, title=None):
    """Drive vs stimulation per channel: the planned u_i(t), the pulses' drives (held over each
    period) and the pulse width or current they are sent with; returns the Figure."""
    channels = schedule.calibration.channels
    figure, axes = subplots(2, len(channels), figsize=(5.5 * len(channels), 6), squeeze=False,
                            sharex=True)
    period = schedule.time[1] - schedule.time[0] if len(schedule.time) > 1 else 0.025
    edges = list(schedule.time) + [schedule.time[-1] + period]
    for column, channel in enumerate(channels):
        index = ("flexor", "extensor").index(channel.muscle)
        top, bottom = axes[0][column], axes[1][column]
        top.plot(planned_t, planned_drives[index], label=f"planned u ({channel.muscle})")
        top.stairs(schedule.drives[index], edges, baseline=None,
                   label=f"pulse drive ({schedule.design.replace('_', ' ')})")
        top.set_ylabel("muscle drive (-)")
        top.set_title(f"{channel.name}: {channel.muscle}, {channel.shape}")
        scale, unit = (1e6, "µs") if channel.modulation == "pulse_width" else (1e3, "mA")
        bottom.stairs(schedule.values[column] * scale, edges, baseline=None, label=channel.modulation)
        bottom.axhline(channel.limit * scale, color="red", ls=":", label="limit")
        bottom.axhline(channel.threshold * scale, color="grey", ls="--", label="threshold")
        bottom.set_ylabel(f"{channel.modulation.replace('_', ' ')} ({unit})")
        bottom.set_xlabel("time from the program's start (s)")
        for axis in (top, bottom):
            axis.grid(alpha=0.3)
            axis.legend(fontsize=8)
    if title:
        figure.suptitle(title)
    return figure
