"""Identification of a recorded run (no ROS): what differed from the model, fitted to the
joint states of a bag with the closed loop's own estimator
(:mod:`~elbow_motor_program.core.execution.estimation`), offline and without the random walk
(the parameters are taken as constant over the run).

The activations the estimator needs come from an observer: the recorded inputs (programs at the
t = 0 the plant reported, streamed commands, external torques) re-executed in the plant
simulator with the nominal model, theta and theta_dot set to the measured ones at every joint
sample, so eqs. (5)-(7) see the measured joint (activations depend on the commands and theta
only). Recorded external torques are known inputs (not estimated); the estimated
``external_torque`` is what acted besides them.
"""

from dataclasses import dataclass
import math

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError, LogError
from elbow_motor_program.core.execution.estimation import ESTIMATED, Samples, WindowFit
from elbow_motor_program.core.execution.plant import PlantSimulator
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.recording.bag import BagReader
from elbow_motor_program.recording.replay import _Recording

#: Joint samples per window of the fit.
WINDOW = 10


@dataclass(frozen=True)
class Identification:
    """The estimate of a bag, how many samples it used, whether the torque was measured."""

    estimate: object
    samples: int
    used_torque: bool
    nominal: ModelParameters

    def lines(self):
        """One line per parameter: the value, its standard deviation, the nominal value."""
        units = {"kappa_f": "N*m/rad", "kappa_e": "N*m/rad", "inertia": "kg*m^2",
                 "viscosity_ratio": "s", "external_torque": "N*m"}
        rows = []
        for name, value, std in zip(ESTIMATED, self.estimate.values, self.estimate.std):
            nominal = 0.0 if name == "external_torque" else getattr(self.nominal, name)
            held = ("; held: not identifiable without the torque"
                    if name == "inertia" and not self.used_torque else "")
            rows.append(f"{name:16s} {value:12.6g} +- {std:.2g} {units[name]:8s} "
                        f"(nominal {nominal:g}{held})")
        return rows


def identify_bag(path, nominal=ModelParameters(), use_torque=True, window=WINDOW):
    """The :class:`Identification` of the run recorded in bag ``path``."""
    recording = _Recording(BagReader(path))
    if recording.snapshot is None and not recording.inputs:
        raise LogError(f"{path} holds no input of the plant: nothing to identify from")
    stamps = recording.stamp
    t = (stamps - stamps[0]) * 1e-9
    plant = PlantSimulator(nominal, theta=float(recording.theta[0]))
    # the observer starts at rest under the command the plant held: its recorded beta, else
    # the first program's beta[0] (programs splice into the command in force without a step)
    if recording.states:
        held = recording.states[0][1]["beta"]
    else:
        first = next((entry.value for entry in recording.inputs if entry.kind == "program"), None)
        held = float(first[1, 0]) if first is not None else plant.state.beta_command
    x = plant._x
    x[2] = held
    x[3], x[4] = (nominal.c_rest * (0.5 + nominal.r_f * (held - x[0])),
                  nominal.c_rest * (0.5 - nominal.r_e * (held - x[0])))
    plant.schedule.initial = (held, None)
    programs = [entry for entry in recording.inputs if entry.kind == "program"]
    starts = dict(zip(map(id, programs), recording.program_starts)) if len(
        recording.program_starts) == len(programs) else {}
    events = []
    for entry in recording.inputs:
        estimate, _, _ = recording.stamp_of(entry.log_time)
        at = starts.get(id(entry))
        events.append((((at if at is not None else estimate) - stamps[0]) * 1e-9, entry))
    events.sort(key=lambda item: item[0])
    a_f, a_e, known = np.empty(len(t)), np.empty(len(t)), np.zeros(len(t))
    pending = iter(events)
    upcoming = next(pending, None)
    torque = 0.0
    for k, sample in enumerate(t):
        while upcoming is not None and upcoming[0] <= sample:
            when, entry = upcoming
            plant.advance_to(when)
            try:
                if entry.kind == "program":
                    plant.load_program(entry.value, start_time=max(when, plant.t))
                elif entry.kind == "command":
                    plant.set_command(*entry.value)
                elif entry.kind == "torque":
                    plant.set_external_torque(entry.value)
                    torque = float(entry.value)
            except InvalidInputError:
                pass  # the plant refused it too
            upcoming = next(pending, None)
        plant.advance_to(sample)
        plant._x[0], plant._x[1] = recording.theta[k], recording.theta_dot[k]  # the observer
        a_f[k], a_e[k], known[k] = plant._x[3], plant._x[4], torque
    fit = WindowFit(nominal, use_torque=use_torque, walk=False)
    measured = recording.torque if use_torque else None
    for first in range(0, len(t) - 1, window):
        part = slice(first, min(first + window + 1, len(t)))
        if part.stop - part.start < 2:
            continue
        fit.add(Samples(t[part], recording.theta[part], recording.theta_dot[part], a_f[part],
                        a_e[part], None if measured is None else measured[part],
                        float(known[part.start])), iterations=3)
    # a second pass, re-linearised at the first pass's estimate
    refit = WindowFit(nominal, use_torque=use_torque, walk=False)
    refit.estimate = fit.estimate.copy()
    for first in range(0, len(t) - 1, window):
        part = slice(first, min(first + window + 1, len(t)))
        if part.stop - part.start < 2:
            continue
        refit.add(Samples(t[part], recording.theta[part], recording.theta_dot[part], a_f[part],
                          a_e[part], None if measured is None else measured[part],
                          float(known[part.start])), iterations=2)
    estimate = refit.result()
    if not all(math.isfinite(v) for v in estimate.values):
        raise LogError(f"{path}: the fit did not converge")
    return Identification(estimate, estimate.samples, use_torque, nominal)
