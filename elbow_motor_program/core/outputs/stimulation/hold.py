"""The stimulated hold: the final posture held on the measured joint angle.

With the muscles stimulated the spinal circuit of eq. (6) is bypassed, and eqs. (2)-(5) give a
joint torque m_f K_f - m_e K_e that does not depend on theta: co-contraction alone has no
positional stiffness, only the viscosity B = 0.03 sigma of eq. (8). Constant hold pulses then
keep whatever offset an impulse error leaves (one pulse of the Fig. 2 movement 1 ms late moves
its end posture by up to 1.4 deg) and let any imbalance (a 30 % weaker flexor, a push) drive the
limb to an end stop. The hold law puts the reflex of eq. (6) back on the measured angle, at a low
gain, with integral action, on the angle predicted for the pulse's instant:

    theta_p = theta_m + theta_dot_m * age,    (the measurement's age at the pulse's instant)
    offset = rest_offset + gain * (pf - theta_p) + z,     dz/dt = integral_gain * (pf - theta_p),
    u_f, u_e = eq. (6) with c = c_rest and beta - theta = offset, clamped to constraint (10),

so the co-contraction stays the model's hold level c_rest (u_f + u_e = c_rest for r_f = r_e) and
only its balance moves. The gain is low on purpose, and the prediction keeps the measurement's
latency (joint-state latency, the pulse period, the publish lead) from eating the law's phase:
the paper's own reflex gain (gain 1) on the raw angle rings and loses stability with 40 ms of
delay at 40 Hz. Chosen on the stimulated plant after the Fig. 2 movement across the closed-loop
matrix's mismatches and a 1 N*m push, judged over the last 0.5 s of 8 s
(tests/test_stimulated_hold.py): the defaults stay within 0.19 deg of Pf and 0.14 deg
peak-to-peak with the angle 80-300 ms old; without the prediction the same gains left 0.7 deg
and a 2.9 deg limit cycle at 200 ms and 35 deg at 300 ms, and gains (0.2, 0.15) with it 85 deg at
300 ms. Without a fresh measurement (older than ``max_age``) the hold falls back to the final
posture's constant pulses (the open-loop hold), and says so.
"""

from dataclasses import dataclass
import math

import numpy as np

from elbow_motor_program.core.model import dynamics
from elbow_motor_program.core.errors import InvalidInputError


@dataclass(frozen=True)
class StimulatedHoldGains:
    """``gain`` [-] (of beta - theta per rad of posture error: the fraction of eq. (6)'s
    reflex), ``integral_gain`` [1/s], ``max_age`` [s]: an older measurement is not used,
    ``prediction`` [-]: the share of the velocity's extrapolation over the measurement's age
    (1: all of it, 0: the raw angle)."""

    gain: float = 0.12
    integral_gain: float = 0.1
    max_age: float = 0.4
    prediction: float = 1.0


class StimulatedHold:
    """The hold law's state for one stimulator: the latest measured angle, the held posture and
    the integrator. :meth:`values` gives each hold pulse's channel values (calibration order),
    within every channel's limit and, towards the last values, its max_step."""

    def __init__(self, calibration, params, frequency, gains=StimulatedHoldGains()):
        self.calibration, self.params, self.gains = calibration, params, gains
        self.period = 1.0 / frequency
        self._measured = None  # (t, theta, theta_dot), t on the stimulator's clock
        self.pf = math.nan
        self.integral = 0.0
        self.feedback = False  # whether the last hold pulse used a measurement
        self._base = dynamics.rest_offset(params)
        for channel in calibration.channels:
            if params.c_rest > channel.max_drive:
                raise InvalidInputError(
                    f"channel {channel.name!r} reaches a drive of at most {channel.max_drive:.3f} "
                    f"within max_{channel.modulation} = {channel.limit:g}; the stimulated hold "
                    f"needs up to c_rest = {params.c_rest:g}")

    def measure(self, t, theta, theta_dot=0.0):
        """The joint angle ``theta`` [rad] and velocity ``theta_dot`` [rad/s] measured at ``t``
        [s, stimulator clock]."""
        if not (math.isfinite(theta) and math.isfinite(theta_dot)):
            return
        if self._measured is None or t >= self._measured[0]:
            self._measured = (float(t), float(theta), float(theta_dot))

    def start(self, pf):
        """A new hold at the posture ``pf`` [rad] (the program's final angle)."""
        self.pf, self.integral = float(pf), 0.0

    def fresh(self, due):
        """The angle at ``due`` predicted from the measurement (angle plus velocity times its
        age: the measurement's latency does not eat the law's phase) if it is at most max_age
        old, else None."""
        if self._measured is None or due - self._measured[0] > self.gains.max_age:
            return None
        t, theta, theta_dot = self._measured
        return theta + theta_dot * max(due - t, 0.0) * self.gains.prediction

    def values(self, due, open_loop, last):
        """Channel values of the hold pulse due at ``due``: the law on the latest angle, or
        ``open_loop`` (the final posture's constant pulses) without a fresh one or a posture."""
        theta = self.fresh(due)
        self.feedback = theta is not None and math.isfinite(self.pf)
        if not self.feedback:
            return np.asarray(open_loop, dtype=float)
        p, g = self.params, self.gains
        low, high = dynamics.offset_bounds(p)
        error = self.pf - theta
        self.integral = min(max(self.integral + g.integral_gain * error * self.period,
                                low - self._base), high - self._base)  # anti-windup
        offset = min(max(self._base + g.gain * error + self.integral, low), high)
        u_f, u_e = dynamics.muscle_inputs(0.0, offset, p.c_rest, p)
        drives = {"flexor": float(u_f), "extensor": float(u_e)}
        values = np.zeros(len(self.calibration.channels))
        for i, channel in enumerate(self.calibration.channels):
            target = float(channel.stimulation(drives[channel.muscle]))
            # the law's own slew: the step bound holds for what is delivered
            values[i] = min(max(target, last[i] - channel.max_step), last[i] + channel.max_step)
        return values

