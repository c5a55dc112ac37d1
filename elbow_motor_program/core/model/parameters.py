"""Model parameters: Table 1 of the paper plus the documented defaults for what it leaves open.

Every field carries its unit and its allowed range in :data:`PARAMETER_SPECS`, which is the one
place the ROS nodes take their parameter descriptors from.
"""

from dataclasses import asdict, dataclass, fields, replace
import hashlib
import math
from types import SimpleNamespace

from elbow_motor_program.core.errors import InvalidInputError, check_range


@dataclass(frozen=True)
class ParameterSpec:
    """Unit, allowed range and meaning of one model parameter."""

    unit: str
    low: float
    high: float
    description: str
    source: str


PARAMETER_SPECS = {
    "m_f": ParameterSpec("rad", 0.01, 2.0, "flexor torque/stiffness ratio m_f of eq. (2)", "Table 1"),
    "m_e": ParameterSpec("rad", 0.01, 2.0, "extensor torque/stiffness ratio m_e of eq. (2)", "Table 1"),
    "tau_f": ParameterSpec("s", 0.001, 1.0, "flexor activation time constant tau_f of eq. (5)", "Table 1"),
    "tau_e": ParameterSpec("s", 0.001, 1.0, "extensor activation time constant tau_e of eq. (5)", "Table 1"),
    "tau_n": ParameterSpec("s", 0.001, 1.0, "excitation time constant tau_N of eq. (7)", "Table 1"),
    "kappa_f": ParameterSpec("N*m/rad", 1.0, 5000.0, "flexor stiffness at full activation kappa_f of eq. (3)", "Table 1"),
    "kappa_e": ParameterSpec("N*m/rad", 1.0, 5000.0, "extensor stiffness at full activation kappa_e of eq. (3)", "Table 1"),
    "inertia": ParameterSpec("kg*m^2", 0.001, 10.0, "forearm moment of inertia I of eq. (8)", "Table 1"),
    "viscosity_ratio": ParameterSpec("s", 0.0, 1.0, "joint viscosity per joint stiffness, B = viscosity_ratio * sigma", "Table 1 (B = 0.03 sigma)"),
    "r_f": ParameterSpec("1/rad", 0.05, 20.0, "reciprocal-inhibition gain r_f of eq. (6a)", "default: Sect. 4.2 shows movements insensitive to r"),
    "r_e": ParameterSpec("1/rad", 0.05, 20.0, "reciprocal-inhibition gain r_e of eq. (6b)", "default: Sect. 4.2 shows movements insensitive to r"),
    "b_f": ParameterSpec("N*m", -100.0, 100.0, "flexor torque offset b_f of eq. (2)", "default: b_f = b_e, they cancel in T"),
    "b_e": ParameterSpec("N*m", -100.0, 100.0, "extensor torque offset b_e of eq. (2)", "default: b_f = b_e, they cancel in T"),
    "c_rest": ParameterSpec("-", 0.001, 1.0, "resting co-activation c of the postures at start and end", "default: not stated in the paper"),
    "theta_min": ParameterSpec("rad", 0.0, math.pi, "lower joint limit of constraint (9)", "eq. (9): 0 deg"),
    "theta_max": ParameterSpec("rad", 0.0, math.pi, "upper joint limit of constraint (9)", "eq. (9): 160 deg"),
}


@dataclass(frozen=True)
class ModelParameters:
    """Parameters of the elbow, muscle and spinal-circuit model (SI units).

    Attributes:
        m_f, m_e: torque/stiffness ratios of eq. (2) [rad] (Table 1: 0.3).
        tau_f, tau_e: muscle activation time constants of eq. (5) [s] (Table 1: 0.050).
        tau_n: excitation time constant of eq. (7) [s] (Table 1: 0.029).
        kappa_f, kappa_e: muscle stiffness at full activation, eq. (3) [N*m/rad] (Table 1: 250).
        inertia: moment of inertia I of the forearm, eq. (8) [kg*m^2] (Table 1: 0.1).
        viscosity_ratio: B / sigma [s]; joint viscosity B = viscosity_ratio * sigma [N*m*s/rad]
            (Table 1: B = 0.03 sigma).
        r_f, r_e: reciprocal-inhibition gains of eqs. (6a), (6b) [1/rad]. Not given by the paper;
            default 1.0 (Sect. 4.2: the movement is insensitive to r).
        b_f, b_e: torque offsets of eq. (2) [N*m]. Not given; default equal (0), so they cancel.
        c_rest: resting co-activation of the start and end postures [-]. Not given; default 0.1.
        theta_min, theta_max: joint range of constraint (9) [rad] (0 and 160 deg).
    """

    m_f: float = 0.3
    m_e: float = 0.3
    tau_f: float = 0.050
    tau_e: float = 0.050
    tau_n: float = 0.029
    kappa_f: float = 250.0
    kappa_e: float = 250.0
    inertia: float = 0.1
    viscosity_ratio: float = 0.03
    r_f: float = 1.0
    r_e: float = 1.0
    b_f: float = 0.0
    b_e: float = 0.0
    c_rest: float = 0.1
    theta_min: float = 0.0
    theta_max: float = math.radians(160.0)

    def __post_init__(self):
        for name, spec in PARAMETER_SPECS.items():
            object.__setattr__(self, name, check_range(
                name, getattr(self, name), spec.low, spec.high,
                unit="" if spec.unit == "-" else spec.unit))
        if self.theta_min >= self.theta_max:
            raise InvalidInputError(
                f"theta_min = {self.theta_min:g} rad must be below theta_max = {self.theta_max:g} rad")

    def replace(self, **changes):
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    def as_dict(self):
        return asdict(self)

    @classmethod
    def names(cls):
        return [f.name for f in fields(cls)]

    @property
    def beta_offset_min(self):
        """Lower bound of beta - theta in constraint (10): -1 / (2 r_f) [rad]."""
        return -1.0 / (2.0 * self.r_f)

    @property
    def beta_offset_max(self):
        """Upper bound of beta - theta in constraint (10): 1 / (2 r_e) [rad]."""
        return 1.0 / (2.0 * self.r_e)

    def digest(self):
        """A short hash of every value (16 hex digits): what a program carries so that a plant
        can tell it was planned with other parameters."""
        text = ",".join(f"{name}={getattr(self, name)!r}" for name in self.names())
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def as_vector(self):
        """The values in :meth:`names` order (the layout of :func:`symbolic_parameters`)."""
        return [getattr(self, name) for name in self.names()]


def symbolic_parameters(vector):
    """A stand-in for ModelParameters whose fields are the entries of ``vector`` (a CasADi
    column in :meth:`ModelParameters.names` order): the generic model code then builds one
    CasADi function that serves every parameter set."""
    return SimpleNamespace(**{name: vector[i] for i, name in enumerate(ModelParameters.names())})
