"""The spinal_plant node and the rest-posture margin: refusal, allow_unstable_rest, diagnostics."""


import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from test_spinal_plant_node import FAST, running

from elbow_motor_program import InvalidInputError, ModelParameters
from elbow_motor_program.core.model.stability import rest_stability
from elbow_motor_program.ros.spinal_plant_node import ALLOW_UNSTABLE_REST, SpinalPlantNode

UNSTABLE = [Parameter("r_f", value=3.0), Parameter("r_e", value=3.0),
            Parameter("c_rest", value=0.2)]  # the user-experience issue
REPORTED = rest_stability(ModelParameters(r_f=3.0, r_e=3.0, c_rest=0.2))
#: rosout keeps its history for late joiners (rcl's rosout QoS: transient local, depth 1000).
ROSOUT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture
def harness(ros_context):
    with running(ros_context) as harness:
        yield harness


def diagnostics_of(harness):
    reports = []
    harness.probe.create_subscription(DiagnosticArray, "/diagnostics", reports.append, 10)
    return reports


def values(report):
    return {v.key: v.value for v in report.status[0].values}


def test_unstable_parameters_are_refused_with_a_reason(harness):
    result = harness.plant.set_parameters_atomically(UNSTABLE)
    assert not result.successful
    for part in ("r_f = 3", "r_e = 3", "c_rest = 0.2", f"r_f = r_e < {REPORTED.r_limit:.4g}",
                 ALLOW_UNSTABLE_REST):
        assert part in result.reason
    params = harness.plant.plant.params
    assert (params.r_f, params.r_e, params.c_rest) == (1.0, 1.0, 0.1)
    # one gain alone past the limit is refused too; a stable change below it is accepted
    assert not harness.plant.set_parameters([Parameter("r_f", value=3.0)])[0].successful
    stable = [Parameter("r_f", value=1.5), Parameter("r_e", value=1.5),
              Parameter("c_rest", value=0.2)]
    assert harness.plant.set_parameters_atomically(stable).successful
    assert harness.plant.rest_stability.stable
    assert harness.plant.rest_stability.r_limit == pytest.approx(REPORTED.r_limit)


def test_allow_unstable_rest_accepts_with_an_error_in_log_and_diagnostics(harness):
    reports = diagnostics_of(harness)
    logs = []
    harness.probe.create_subscription(Log, "/rosout", logs.append, ROSOUT_QOS)
    assert harness.plant.set_parameters([Parameter(ALLOW_UNSTABLE_REST, value=True)])[0].successful
    assert harness.plant.set_parameters_atomically(UNSTABLE).successful
    assert harness.plant.plant.params.r_f == 3.0 and not harness.plant.rest_stability.stable

    assert harness.spin_until(lambda: any(values(r).get("rest_stable") == "false" for r in reports))
    report = next(r for r in reports if values(r).get("rest_stable") == "false")
    assert report.status[0].level == DiagnosticStatus.ERROR
    assert float(values(report)["rest_growth_rate"]) == pytest.approx(REPORTED.growth_rate,
                                                                      rel=1e-5)
    assert float(values(report)["rest_damping_ratio"]) < 0.0
    assert float(values(report)["rest_r_limit"]) == pytest.approx(REPORTED.r_limit, rel=1e-5)
    assert harness.spin_until(lambda: any(
        m.name == "spinal_plant" and m.level == Log.ERROR and "UNSTABLE" in m.msg for m in logs))

    # the flag cannot be withdrawn while the parameters in force cannot hold still
    result = harness.plant.set_parameters([Parameter(ALLOW_UNSTABLE_REST, value=False)])[0]
    assert not result.successful and "c_rest = 0.2" in result.reason


def test_diagnostics_carry_the_margin_of_the_defaults(harness):
    reports = diagnostics_of(harness)
    assert harness.spin_until(lambda: reports, timeout=5)
    margin = rest_stability(ModelParameters())
    report = values(reports[-1])
    assert report["rest_stable"] == "true"
    assert float(report["rest_growth_rate"]) == pytest.approx(margin.growth_rate, rel=1e-5)
    assert float(report["rest_damping_ratio"]) == pytest.approx(margin.damping_ratio, rel=1e-5)
    assert float(report["rest_r_limit"]) == pytest.approx(margin.r_limit, rel=1e-5)
    assert reports[-1].status[0].level != DiagnosticStatus.ERROR  # (WARN on a late tick)


def test_an_unstable_configuration_does_not_start_unless_allowed(ros_context):
    with pytest.raises(InvalidInputError, match="refusing to start.*c_rest = 0.2"):
        SpinalPlantNode(context=ros_context, parameter_overrides=UNSTABLE)
    with running(ros_context, FAST + UNSTABLE + [Parameter(ALLOW_UNSTABLE_REST, value=True)]) as h:
        assert not h.plant.rest_stability.stable
        assert h.plant.rest_stability.growth_rate == pytest.approx(REPORTED.growth_rate)
