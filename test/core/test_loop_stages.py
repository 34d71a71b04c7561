"""The per-sample stages the nodes and closed_loop.simulate share."""

import math

import pytest

from dualjoint_ros.core.actuator_health import ActuatorHealthMonitor
from dualjoint_ros.core.allocation import allocate
from dualjoint_ros.core.control_law import AppliedTorqueMonitor, JointController
from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.loop_stages import (
    AllocationSettings,
    AllocationStage,
    ControlStage,
    FusionStage,
)
from dualjoint_ros.core.sensing import FilteredDifference, SensorFaultMonitor
from dualjoint_ros.core.signals import ActuatorReading, JointReading, ReferencePoint

GEOMETRY = Geometry()
PERIOD_NS = 2_000_000


def fusion(method='least_squares'):
    return FusionStage(GEOMETRY, SensorFaultMonitor(), FilteredDifference(40.0), method)


def reading_at(gamma, gamma_dot=0.0, forces=(100.0, -50.0)):
    (rho_1, rho_2), (j_1, j_2) = GEOMETRY.lengths(gamma), GEOMETRY.jacobian(gamma)
    return ActuatorReading(rho_1, rho_2, j_1 * gamma_dot, j_2 * gamma_dot, *forces)


def test_fusion_gives_angle_velocity_and_torque_of_eqs_3_to_5():
    stage = fusion()
    joint = stage.step(PERIOD_NS, reading_at(0.6, 0.4))
    j_1, j_2 = GEOMETRY.jacobian(0.6)
    assert joint.gamma == pytest.approx(0.6, abs=1e-9)
    assert joint.gamma_dot == pytest.approx(0.4, rel=1e-6)
    assert joint.torque == pytest.approx(j_1 * 100.0 - j_2 * 50.0)
    assert stage.last_stamp_ns == PERIOD_NS and stage.last_result.gamma == joint.gamma


def test_fusion_answers_nothing_with_both_sensors_faulty_and_resets_its_history():
    bad = ActuatorReading(math.nan, math.nan, 0.0, 0.0, 0.0, 0.0)
    assert fusion().step(PERIOD_NS, bad) is None
    stage = fusion('filtered_difference')
    first = [stage.step(k * PERIOD_NS, reading_at(0.6 + 1e-3 * k)) for k in (2, 3, 4)]
    assert first[-1].gamma_dot != 0.0  # the velocity filter ran
    stage.reset()
    assert stage.last_stamp_ns is None
    again = [stage.step(k * PERIOD_NS, reading_at(0.6 + 1e-3 * k)) for k in (2, 3, 4)]
    assert again == first  # the velocity filter started afresh as the first time


def test_control_stage_takes_dt_from_the_stamps_and_restarts_bumpless():
    controller = JointController(controller_type='pid', inertia_estimate=0.71,
                                 sample_period=0.002)
    twin = JointController(controller_type='pid', inertia_estimate=0.71, sample_period=0.002)
    stage = ControlStage(controller, AppliedTorqueMonitor(2.0), 0.002)
    reference = ReferencePoint(0.8, 0.0, 0.0)
    joint = JointReading(0.7, 0.0, 0.0)
    out = [stage.step(stamp, reference, joint) for stamp in (PERIOD_NS, 3 * PERIOD_NS)]
    expected = [twin.step(0.8, 0.0, 0.0, 0.7, 0.0, dt, False) for dt in (0.002, 0.004)]
    assert [o.torque for o in out] == [e.torque for e in expected]
    stage.reset()
    twin.reset()
    assert stage.last_stamp_ns is None
    assert stage.step(10 * PERIOD_NS, reference, joint).torque == \
        twin.step(0.8, 0.0, 0.0, 0.7, 0.0, 0.002, False).torque


def allocation(declared=-1, auto_detect=True):
    return AllocationStage(GEOMETRY, ActuatorHealthMonitor(),
                           AllocationSettings(declared_failed=declared, auto_detect=auto_detect))


def test_allocation_stage_is_eqs_8_to_10_and_remembers_what_it_sent():
    stage = allocation()
    command = stage.step(5.0, 0.6)
    j_1, j_2 = GEOMETRY.jacobian(0.6)
    expected = allocate(j_1, j_2, 0.6, 5.0, 'two_norm', 510.0)
    assert (command.force_1, command.force_2) == (expected.f_1, expected.f_2)
    assert stage.sent == (expected.f_1, expected.f_2) and not stage.saturated


def test_allocation_stage_puts_all_on_the_healthy_actuator_and_holds_with_none_left():
    stage = allocation(declared=0)
    command = stage.step(5.0, 0.6)
    assert command.force_1 == 0.0 and command.force_2 != 0.0
    stage.health.failed[1] = True  # detected on top of the declared failure
    assert stage.step(5.0, 0.6) is None  # both failed: valves centred, no force
    assert stage.sent == (0.0, 0.0)
    assert allocation(auto_detect=False).failed() == (False, False)


def test_allocation_stage_detects_a_missing_force_only_with_auto_detection():
    for auto_detect, latched in ((True, [True, False]), (False, [False, False])):
        stage = allocation(auto_detect=auto_detect)
        command = stage.step(20.0, 0.6)
        for _ in range(200):  # actuator 1 gives nothing: 0.4 s, past the start's settling
            stage.measure((0.0, command.force_2), 0.002)
        assert stage.health.failed == latched
