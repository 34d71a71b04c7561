"""Tests of the simulated joint plant: dynamics, friction, end stops, sensors and faults."""

import dataclasses
import math
import time

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.hydraulics import FORCE_MODELS
from dualjoint_ros.core.plant import JointPlant, PlantSample
from dualjoint_ros.core.plant_inputs import Disturbance, PlantError, SENSORS

PERIOD = 0.002
QUIET = {'length_noise_std': 0.0, 'length_quantization': 0.0, 'velocity_noise_std': 0.0,
         'force_noise_std': 0.0}
FRICTIONLESS = {'viscous_friction': 0.0, 'coulomb_friction': 0.0}


class IdealForce:
    """A force source with no dynamics, for closed-form checks of the joint dynamics."""

    def __init__(self, force=0.0):
        self.initial_force = self.force = force

    def reset(self):
        self.force = self.initial_force

    def advance(self, force_command, piston_velocity, dt, centred):
        if not centred:  # held: no oil column to model, the force stays as it was
            self.force = force_command
        return self.force


def _run(plant, seconds, command_1=0.0, command_2=0.0):
    return [plant.advance(command_1, command_2, PERIOD) for _ in range(round(seconds / PERIOD))]


# --------------------------------------------------------------------------------------------
# Physics


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_zero_force_and_no_friction_hold_the_joint_still(model):
    plant = JointPlant(force_model=model, initial_angle=0.6, **FRICTIONLESS)
    samples = _run(plant, 0.5)
    assert all(s.gamma == 0.6 and s.gamma_dot == 0.0 for s in samples)
    assert all(s.force_1 == 0.0 and s.force_2 == 0.0 for s in samples)
    assert samples[-1].time == pytest.approx(0.5)


def test_constant_torque_gives_the_closed_form_motion():
    torque, inertia, seconds = 2.0, 0.71, 0.2
    plant = JointPlant(force_model='rate_limited', inertia=inertia, initial_angle=0.5,
                       disturbance=Disturbance('constant', torque), **FRICTIONLESS)
    sample = _run(plant, seconds)[-1]
    acceleration = torque / inertia
    assert sample.gamma_dot == pytest.approx(acceleration * seconds, rel=1e-9)
    # Semi-implicit Euler is first order: its position error is a h t / 2.
    assert sample.gamma == pytest.approx(0.5 + 0.5 * acceleration * seconds ** 2,
                                         abs=acceleration * 1e-4 * seconds)


@pytest.mark.parametrize('forces', [(40.0, 40.0), (60.0, -20.0), (0.0, -50.0)])
def test_actuator_forces_drive_the_joint_through_the_jacobian_transpose(forces):
    geometry = Geometry()
    # The sources hold their forces from t = 0: the plant's integrator takes a force as
    # continuous over a substep (as every force loop's is), not as a jump at its start.
    sources = iter([IdealForce(forces[0]), IdealForce(forces[1])])
    plant = JointPlant(force_loop_factory=lambda: next(sources), initial_angle=0.6,
                       **FRICTIONLESS)
    samples = _run(plant, 0.3, *forces)

    def rhs(_t, state):
        j_1, j_2 = geometry.jacobian(state[0])
        return [state[1], (j_1 * forces[0] + j_2 * forces[1]) / 0.71]

    times = [s.time for s in samples]
    reference = solve_ivp(rhs, (0.0, times[-1]), [0.6, 0.0], t_eval=times, rtol=1e-11,
                          atol=1e-12)
    assert np.max(np.abs(reference.y[0] - [s.gamma for s in samples])) < 1e-4
    assert np.max(np.abs(reference.y[1] - [s.gamma_dot for s in samples])) < 1e-3
    assert abs(samples[-1].gamma - 0.6) > 0.01


def test_rate_limited_loops_in_the_plant_match_an_independent_solution():
    plant = JointPlant(force_model='rate_limited', initial_angle=0.7, **FRICTIONLESS)
    geometry, tau = Geometry(), 1.0 / (2.0 * math.pi * 100.0)
    samples = _run(plant, 0.2, 30.0, -30.0)

    def rhs(t, state):
        j_1, j_2 = geometry.jacobian(state[0])
        force = 30.0 * (1.0 - math.exp(-t / tau))
        return [state[1], (j_1 - j_2) * force / 0.71]

    times = [s.time for s in samples]
    reference = solve_ivp(rhs, (0.0, times[-1]), [0.7, 0.0], t_eval=times, rtol=1e-11,
                          atol=1e-12)
    assert np.max(np.abs(reference.y[0] - [s.gamma for s in samples])) < 1e-4
    assert samples[-1].force_1 == pytest.approx(30.0, rel=1e-9)


def test_viscous_friction_decays_the_velocity_exponentially():
    plant = JointPlant(force_model='rate_limited', viscous_friction=0.2, coulomb_friction=0.0)
    plant.reset(0.3, initial_velocity=1.0)
    samples = _run(plant, 0.5)
    for sample in samples[::25]:
        assert sample.gamma_dot == pytest.approx(math.exp(-0.2 * sample.time / 0.71), rel=1e-4)


def test_coulomb_friction_decelerates_at_a_constant_rate_and_stops():
    plant = JointPlant(force_model='rate_limited', viscous_friction=0.0, coulomb_friction=0.5,
                       coulomb_velocity=1e-3)
    plant.reset(0.3, initial_velocity=1.0)
    samples = _run(plant, 2.0)
    for sample in samples[:600:20]:
        assert sample.gamma_dot == pytest.approx(1.0 - 0.5 * sample.time / 0.71, abs=1e-3)
    assert abs(samples[-1].gamma_dot) < 1e-3
    stop_time = 0.71 / 0.5
    assert samples[-1].gamma == pytest.approx(0.3 + 0.5 * stop_time, abs=0.01)


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_friction_dissipates_energy(model):
    plant = JointPlant(force_model=model, viscous_friction=0.5, coulomb_friction=0.5)
    plant.reset(1.2, initial_velocity=-1.0)
    samples = _run(plant, 1.5)
    energy = [0.5 * 0.71 * s.gamma_dot ** 2 for s in samples]
    if model == 'rate_limited':
        # The forces are exactly zero: friction is the only torque, so the energy never rises.
        assert all(b <= a for a, b in zip(energy, energy[1:], strict=False))
    assert energy[-1] < 1e-3 * 0.5 * 0.71
    assert min(s.gamma for s in samples) > plant.end_stops[0]


def _uncompensated_force(rho_dot):
    """Return -A rho_dot / (Q_max K_p), the zero-command force of a loop with c_v = 0."""
    return -2.0e-4 * rho_dot / (6.1e-5 * 4.8e-3)


def _coast(options):
    plant = JointPlant(force_model='valve_chamber', force_loop_options=options,
                       **FRICTIONLESS)
    plant.reset(0.6, initial_velocity=1.0)
    return _run(plant, 0.02)


def test_the_compensated_valve_loops_let_a_moving_joint_coast_under_zero_force():
    # Measured at 20 ms: forces -0.018 and -0.010 N against the 23.4 and 30.9 N the
    # uncompensated loops would leave; gamma_dot 0.9981 rad/s.  The largest forces, 4.1 and
    # 5.5 N, come from the spool lag just after the velocity step at t = 0.
    samples = _coast({})
    sample = samples[-1]
    for force, rho_dot in ((sample.force_1, sample.rho_1_dot),
                           (sample.force_2, sample.rho_2_dot)):
        assert abs(_uncompensated_force(rho_dot)) > 20.0
        assert abs(force) < 0.01 * abs(_uncompensated_force(rho_dot))
    assert max(max(abs(s.force_1), abs(s.force_2)) for s in samples) < 10.0
    assert 0.995 < sample.gamma_dot < 1.0


def test_the_valve_loops_resist_motion_when_commanded_zero_force():
    # Without velocity compensation the loops open the valve only on a force error, so a
    # moving piston leaves -A rho_dot / (Q_max K_p) (the sqrt of the valve flow and the
    # deceleration shift it by about 1.5 %).  Measured: -21.9 and 28.8 N, gamma_dot 0.945.
    uncompensated = _coast({'velocity_compensation': 0.0})[-1]
    compensated = _coast({})[-1]
    for force, rho_dot in ((uncompensated.force_1, uncompensated.rho_1_dot),
                           (uncompensated.force_2, uncompensated.rho_2_dot)):
        assert force * rho_dot < 0.0
        assert force == pytest.approx(_uncompensated_force(rho_dot), rel=0.03)
    assert 0.0 < uncompensated.gamma_dot < 1.0
    assert 10.0 * (1.0 - compensated.gamma_dot) < 1.0 - uncompensated.gamma_dot


@pytest.mark.parametrize(('torque', 'side'), [(40.0, 1), (-40.0, 0)])
def test_end_stops_hold_against_the_attainable_torque(torque, side):
    plant = JointPlant(force_model='rate_limited', disturbance=Disturbance('constant', torque),
                       **FRICTIONLESS)
    stop = plant.end_stops[side]
    samples = _run(plant, 1.5)
    gammas = np.array([s.gamma for s in samples])
    penetration = torque / plant.stop_stiffness
    assert np.max(np.abs(gammas[-100:] - (stop + penetration))) < 2e-4
    assert abs(samples[-1].gamma_dot) < 1e-3
    # Impact at v = sqrt(2 |tau| d / I); then I x'' = |tau| - k x - c x' until x' = 0.
    inertia, k, c = plant.inertia, plant.stop_stiffness, plant.stop_damping
    impact_speed = math.sqrt(2.0 * abs(torque) * abs(stop - 0.25 * math.pi) / inertia)

    def rhs(_t, state):
        return [state[1], (abs(torque) - k * state[0] - c * state[1]) / inertia]

    def turning(_t, state):
        return state[1]

    turning.terminal = True
    reference = solve_ivp(rhs, (0.0, 1.0), [0.0, impact_speed], events=turning, rtol=1e-10,
                          atol=1e-12)
    overshoot = reference.y_events[0][0][0]
    beyond = (gammas - stop) * math.copysign(1.0, torque)
    assert np.max(beyond) == pytest.approx(overshoot, rel=0.03)  # 2 ms samples of the peak
    assert overshoot > 5.0 * abs(penetration)


def test_end_stop_impact_does_not_pull_the_joint_back_into_the_stop():
    plant = JointPlant(force_model='rate_limited', **FRICTIONLESS)
    upper = plant.end_stops[1]
    plant.reset(upper - 0.05, initial_velocity=2.0)
    samples = _run(plant, 0.3)
    gammas = [s.gamma for s in samples]
    assert max(gammas) < upper + 0.02
    assert samples[-1].gamma_dot <= 0.0
    assert samples[-1].gamma < upper


def test_disturbance_kinds_closed_forms():
    assert Disturbance().torque(3.0) == 0.0
    assert Disturbance('constant', 2.0, start_time=5.0).torque(0.0) == 2.0
    step = Disturbance('step', -1.5, start_time=0.5)
    assert (step.torque(0.49), step.torque(0.5)) == (0.0, -1.5)
    sine = Disturbance('sine', 3.0, start_time=1.0, frequency_hz=2.0)
    assert sine.torque(0.9) == 0.0
    assert sine.torque(1.125) == pytest.approx(3.0)


def test_a_step_disturbance_starts_at_its_time():
    plant = JointPlant(force_model='rate_limited', initial_angle=0.5,
                       disturbance=Disturbance('step', 1.0, start_time=0.1), **FRICTIONLESS)
    samples = _run(plant, 0.2)
    assert all(s.gamma == 0.5 for s in samples if s.time <= 0.1 + 1e-9)
    assert samples[-1].gamma_dot == pytest.approx(0.1 / 0.71, rel=1e-6)


# --------------------------------------------------------------------------------------------
# Sample contents, determinism, cost


def test_sample_holds_the_kinematics_of_the_true_state():
    plant = JointPlant(force_model='rate_limited', **QUIET)
    plant.reset(0.4, initial_velocity=0.5)
    sample = plant.advance(10.0, -10.0, PERIOD)
    geometry = Geometry()
    rho = geometry.lengths(sample.gamma)
    j = geometry.jacobian(sample.gamma)
    assert (sample.rho_1, sample.rho_2) == pytest.approx(rho, abs=1e-15)
    assert (sample.rho_1_dot, sample.rho_2_dot) == pytest.approx(
        (j[0] * sample.gamma_dot, j[1] * sample.gamma_dot), abs=1e-15)
    assert (sample.measured_rho_1, sample.measured_rho_2) == (sample.rho_1, sample.rho_2)
    assert sample.measured_force_1 == sample.force_1 == plant.force_loops[0].force
    assert [f.name for f in dataclasses.fields(PlantSample)] == [
        'time', 'gamma', 'gamma_dot', 'rho_1', 'rho_2', 'rho_1_dot', 'rho_2_dot', 'force_1',
        'force_2', 'measured_rho_1', 'measured_rho_2', 'measured_rho_1_dot',
        'measured_rho_2_dot', 'measured_force_1', 'measured_force_2']
    with pytest.raises(dataclasses.FrozenInstanceError):
        sample.gamma = 0.0
    assert not hasattr(sample, '__dict__')


def _commands(index):
    return 80.0 * math.sin(0.02 * index), -60.0 * math.cos(0.03 * index)


def test_same_seed_gives_identical_samples_and_another_seed_differs():
    plants = [JointPlant(seed=seed) for seed in (11, 11, 12)]
    runs = [[p.advance(*_commands(i), PERIOD) for i in range(300)] for p in plants]
    assert runs[0] == runs[1]
    assert [s.gamma for s in runs[0]] == [s.gamma for s in runs[2]]
    assert all(a.measured_force_1 != b.measured_force_1
               for a, b in zip(runs[0], runs[2], strict=True))
    plants[0].reset(seed=11)
    again = [plants[0].advance(*_commands(i), PERIOD) for i in range(300)]
    assert again == runs[1]


def test_a_fault_in_one_sensor_leaves_the_noise_of_the_others_unchanged():
    healthy, faulty = JointPlant(seed=3), JointPlant(seed=3)
    faulty.set_sensor_fault('force_1', 'noise', 5.0)
    a = _run(healthy, 0.1, 20.0, 20.0)
    b = _run(faulty, 0.1, 20.0, 20.0)
    assert [s.measured_rho_2 for s in a] == [s.measured_rho_2 for s in b]
    assert [s.measured_force_2 for s in a] == [s.measured_force_2 for s in b]
    assert [s.measured_force_1 for s in a] != [s.measured_force_1 for s in b]


@pytest.mark.parametrize(('model', 'substep', 'options'), [
    ('valve_chamber', 1e-4, {}),
    ('rate_limited', 1e-4, {}),
])
def test_advance_at_500_hz_costs_well_under_a_millisecond(model, substep, options):
    plant = JointPlant(force_model=model, max_substep=substep, force_loop_options=options)
    best = math.inf
    for _repeat in range(3):
        start = time.perf_counter()
        for index in range(200):
            plant.advance(*_commands(index), PERIOD)
        best = min(best, (time.perf_counter() - start) / 200)
    assert best < 1e-3


# --------------------------------------------------------------------------------------------
# Sensors


def test_sensor_noise_has_the_configured_statistics():
    plant = JointPlant(force_model='rate_limited', seed=5, **FRICTIONLESS)
    samples = _run(plant, 8.0)
    count = len(samples)
    for name, std in (('rho_1', 1e-5), ('rho_2', 1e-5), ('rho_1_dot', 1e-3),
                      ('rho_2_dot', 1e-3), ('force_1', 0.5), ('force_2', 0.5)):
        error = np.array([getattr(s, 'measured_' + name) - getattr(s, name) for s in samples])
        assert np.std(error) == pytest.approx(std, rel=0.06), name
        assert abs(np.mean(error)) < 4.0 * std / math.sqrt(count), name
    lengths = np.array([s.measured_rho_1 for s in samples]) / 1e-6
    assert np.max(np.abs(lengths - np.round(lengths))) < 1e-6


def test_length_quantization_rounds_to_the_step():
    plant = JointPlant(force_model='rate_limited', length_noise_std=0.0,
                       length_quantization=1e-4)
    plant.reset(0.3, initial_velocity=0.7)
    for sample in _run(plant, 0.3):
        for true, measured in ((sample.rho_1, sample.measured_rho_1),
                               (sample.rho_2, sample.measured_rho_2)):
            assert measured == round(true / 1e-4) * 1e-4
            assert abs(measured - true) <= 0.5e-4 + 1e-15


def test_dropout_reads_nan_on_that_sensor_only_and_recovers():
    plant = JointPlant()
    plant.set_sensor_fault('rho_2', 'dropout')
    sample = plant.advance(10.0, 10.0, PERIOD)
    assert math.isnan(sample.measured_rho_2)
    others = [getattr(sample, 'measured_' + n) for n in SENSORS if n != 'rho_2']
    assert all(math.isfinite(v) for v in others)
    assert math.isfinite(sample.rho_2)
    plant.set_sensor_fault('rho_2', 'none')
    assert abs(plant.advance(10.0, 10.0, PERIOD).measured_rho_2 - sample.rho_2) < 1e-4


def test_stuck_sensor_holds_the_last_valid_reading_while_the_joint_moves():
    plant = JointPlant(force_model='rate_limited', **FRICTIONLESS)
    plant.reset(0.5, initial_velocity=0.5)
    last = plant.advance(0.0, 0.0, PERIOD)
    plant.set_sensor_fault('rho_1', 'stuck')
    samples = _run(plant, 0.2)
    assert all(s.measured_rho_1 == last.measured_rho_1 for s in samples)
    assert samples[-1].rho_1 - last.rho_1 > 1e-3


def test_bias_and_extra_noise_faults_shift_and_widen_the_readings():
    plant = JointPlant(force_model='rate_limited', seed=9, **FRICTIONLESS)
    plant.set_sensor_fault('rho_1_dot', 'bias', 0.02)
    plant.set_sensor_fault('force_2', 'noise', 2.0)
    samples = _run(plant, 4.0)
    bias = np.array([s.measured_rho_1_dot - s.rho_1_dot for s in samples])
    assert np.mean(bias) == pytest.approx(0.02, abs=2e-4)
    noise = np.array([s.measured_force_2 - s.force_2 for s in samples])
    assert np.std(noise) == pytest.approx(math.hypot(0.5, 2.0), rel=0.06)
    assert plant.sensor_fault('force_2').magnitude == 2.0


def test_lag_fault_is_a_first_order_lag_of_the_reading():
    plant = JointPlant(force_model='rate_limited', inertia=1e3, **QUIET)
    plant.set_sensor_fault('force_1', 'lag', 0.05)
    samples = _run(plant, 0.6, 100.0, 0.0)
    alpha = 1.0 - math.exp(-PERIOD / 0.05)
    expected = 0.0
    for sample in samples:
        expected += alpha * (sample.force_1 - expected)
        assert sample.measured_force_1 == pytest.approx(expected, abs=1e-9)
    index = round(0.05 / PERIOD)
    assert samples[index].measured_force_1 == pytest.approx(100.0 * (1 - math.exp(-1)), abs=8)
    assert samples[-1].measured_force_1 == pytest.approx(100.0, rel=1e-3)


# --------------------------------------------------------------------------------------------
# Actuator faults


def test_zero_fault_collapses_the_force_and_recovery_builds_it_again():
    plant = JointPlant(force_model='rate_limited')
    _run(plant, 0.05, 50.0, 50.0)
    plant.set_actuator_fault(1, 'zero')
    samples = _run(plant, 0.05, 50.0, 50.0)
    assert all(s.force_1 == 0.0 for s in samples)
    assert samples[-1].force_2 == pytest.approx(50.0)
    plant.set_actuator_fault(1, 'none')
    first = plant.advance(50.0, 50.0, PERIOD)
    assert 0.0 < first.force_1 < 50.0


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_stuck_actuator_freezes_its_force_whatever_the_command(model):
    plant = JointPlant(force_model=model)
    before = _run(plant, 0.05, 80.0, 0.0)[-1]
    plant.set_actuator_fault(1, 'stuck')
    samples = _run(plant, 0.1, -200.0, 0.0)
    assert all(s.force_1 == before.force_1 for s in samples)
    assert plant.actuator_fault(1).mode == 'stuck'


@pytest.mark.parametrize(('model', 'tolerance'), [('rate_limited', 1e-9), ('valve_chamber', 1.0)])
def test_fraction_fault_reaches_only_that_fraction_of_the_command(model, tolerance):
    plant = JointPlant(force_model=model, inertia=1e3)
    plant.set_actuator_fault(2, 'fraction', 0.4)
    sample = _run(plant, 0.1, 100.0, 100.0)[-1]
    assert sample.force_2 == pytest.approx(40.0, abs=tolerance)
    assert sample.force_1 == pytest.approx(100.0, abs=tolerance)


def test_reset_clears_faults_and_returns_the_initial_sample():
    plant = JointPlant(initial_angle=0.5)
    plant.set_sensor_fault('rho_1', 'dropout')
    plant.set_actuator_fault(2, 'zero')
    _run(plant, 0.05, 30.0, 30.0)
    sample = plant.reset(0.9)
    assert (sample.time, sample.gamma, sample.gamma_dot) == (0.0, 0.9, 0.0)
    assert math.isfinite(sample.measured_rho_1)
    assert plant.sensor_fault('rho_1').mode == 'none'
    assert plant.actuator_fault(2).mode == 'none'
    assert plant.last_sample is sample
    assert plant.reset().gamma == 0.5


# --------------------------------------------------------------------------------------------
# Valves centred: the safe state holds the joint (issue 16)

HOLD_STIFFNESS = 4.0 * 2.0e8 * 2.0e-4 ** 2 / 1.0e-4  # N/m per actuator: 4 beta_e A^2 / V_t
HOLD_DAMPING = 2.0e-4 ** 2 / 1.0e-13  # N s/m per actuator: A^2 / C_tp, the leakage in series


def _arm(gamma):
    j_1, j_2 = Geometry().jacobian(gamma)
    return j_1 * j_1 + j_2 * j_2


def _coasting(model, speed=0.4, **options):
    """Return a plant moving at about speed rad/s at 45 deg under zero force (no noise)."""
    plant = JointPlant(force_model=model, initial_angle=math.pi / 4 - 0.02, **QUIET, **options)
    plant.reset(initial_velocity=speed)
    _run(plant, 0.05)
    return plant


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_centred_valves_stop_a_joint_moving_at_0_4_rad_s_near_where_the_hold_began(model):
    plant = _coasting(model)
    speed, start = plant.gamma_dot, plant.gamma
    assert speed == pytest.approx(0.4, abs=0.03)
    samples = [plant.advance(0.0, 0.0, PERIOD, valves_centred=True)
               for _ in range(round(5.0 / PERIOD))]
    assert plant.valves_centred and plant.hold_angle == start and plant.hold_time > 0.0
    offsets = [s.gamma - start for s in samples]
    # The oil columns form a spring k_j = k (j_1^2 + j_2^2) (1057 N m/rad at 45 deg): the joint
    # swings on by speed sqrt(I / k_j) = 10 mrad, then springs back and comes to rest where the
    # leakage flow that stopping it took leaves it: I speed / (c (j_1^2 + j_2^2)) = 0.2 mrad.
    k_joint = HOLD_STIFFNESS * _arm(start)
    overshoot = speed * math.sqrt(0.71 / k_joint)
    assert max(offsets) == pytest.approx(overshoot, rel=0.1)
    assert overshoot < 11e-3
    rest = 0.71 * speed / (HOLD_DAMPING * _arm(start))
    assert abs(offsets[-1]) < rest + 0.5e-3  # plus the swing's last 0.2 mrad (friction, decay)
    creep = (offsets[-1] - offsets[-round(1.0 / PERIOD)]) / 1.0  # rad/s over the last second
    print(f'\n{model}: {speed:.3f} rad/s, held: swung on {1e3 * max(offsets):.2f} mrad, rest '
          f'{1e3 * offsets[-1]:.3f} mrad from the hold point after 5 s, creep '
          f'{1e6 * creep:.3f} urad/s')
    assert abs(creep) < 1e-6  # rad/s (0.001 mrad/s): with no load nothing makes it creep
    # Zero force, by contrast, lets it run on: friction alone stops it after 0.2 rad or more.
    free = _coasting(model)
    _run(free, 1.0)
    assert free.gamma - start > 0.2


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_a_torque_step_on_the_held_joint_deflects_it_torque_over_stiffness(model):
    # Leakage off, so that the oil columns are pure springs; damping from viscous friction
    # (critical: 2 sqrt(k_j I) = 55 N m s/rad) lets it settle within 0.3 s.
    options = ({'force_loop_options': {'leakage': 0.0}} if model == 'valve_chamber'
               else {'force_loop_options': {'hold_creep_rate': 0.0}})
    torque = 5.0
    plant = JointPlant(force_model=model, initial_angle=math.pi / 4, viscous_friction=55.0,
                       coulomb_friction=0.0, **QUIET, **options)
    plant.advance(0.0, 0.0, PERIOD, valves_centred=True)
    start = plant.gamma
    plant.set_disturbance(Disturbance('constant', torque))
    for _ in range(round(1.0 / PERIOD)):
        plant.advance(0.0, 0.0, PERIOD, valves_centred=True)
    k_joint = plant.hold_stiffness(start)
    assert k_joint == pytest.approx(HOLD_STIFFNESS * _arm(start), rel=1e-12)
    # At 5 mrad of deflection the arms change by 0.1 %: k_j is taken at the start.
    assert plant.gamma - start == pytest.approx(torque / k_joint, rel=0.01)
    assert abs(plant.gamma_dot) < 1e-6


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_a_held_joint_creeps_under_a_sustained_load_at_the_leakage_rate(model):
    # Under a constant load torque w the leakage lets the joint creep at
    # w / (c (j_1^2 + j_2^2)), c = A^2 / C_tp: 0.76 mrad/s per N m at 45 deg.
    torque = 2.0
    plant = JointPlant(force_model=model, initial_angle=math.pi / 4, **FRICTIONLESS, **QUIET)
    plant.set_disturbance(Disturbance('constant', torque))
    samples = [plant.advance(0.0, 0.0, PERIOD, valves_centred=True)
               for _ in range(round(8.0 / PERIOD))]
    expected = torque / (HOLD_DAMPING * _arm(samples[-1].gamma))
    last = samples[-round(2.0 / PERIOD):]  # a fit over the last 2 s: the swing has died down
    creep = np.polyfit([s.time for s in last], [s.gamma for s in last], 1)[0]
    print(f'\n{model}: creep under {torque} N m: {1e3 * creep:.3f} mrad/s '
          f'(closed form {1e3 * expected:.3f})')
    assert creep == pytest.approx(expected, rel=0.02)
    assert 1e3 * creep / torque == pytest.approx(0.76, abs=0.01)


def test_a_plain_zero_force_command_is_not_a_hold():
    plant = _coasting('valve_chamber')
    plant.advance(0.0, 0.0, PERIOD, valves_centred=True)
    assert plant.valves_centred
    plant.advance(0.0, 0.0, PERIOD)
    assert not plant.valves_centred and plant.hold_angle is None and plant.hold_time is None
    with pytest.raises(PlantError, match='valves_centred must be True or False'):
        plant.advance(0.0, 0.0, PERIOD, valves_centred=1)


def test_a_hold_goes_on_across_calls_and_a_new_one_starts_where_the_joint_is():
    plant = _coasting('rate_limited')
    first = plant.gamma
    plant.advance(0.0, 0.0, PERIOD, valves_centred=True)
    plant.advance(0.0, 0.0, PERIOD, valves_centred=True)
    assert plant.hold_angle == first
    _run(plant, 0.1, 20.0, -20.0)
    plant.advance(0.0, 0.0, PERIOD, valves_centred=True)
    assert plant.hold_angle != first
    plant.reset()
    assert not plant.valves_centred


# --------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(('options', 'match'), [
    ({'inertia': 0.0}, 'inertia must be > 0'),
    ({'inertia': math.inf}, 'inertia must be finite'),
    ({'viscous_friction': -0.1}, 'viscous_friction must be >= 0'),
    ({'coulomb_friction': math.nan}, 'coulomb_friction must be finite'),
    ({'coulomb_velocity': 0.0}, 'coulomb_velocity must be > 0'),
    ({'length_noise_std': -1e-5}, 'length_noise_std must be >= 0'),
    ({'force_noise_std': '0.5'}, 'force_noise_std must be a number'),
    ({'end_stops': (1.0, 0.5)}, 'end_stops must satisfy lower < upper'),
    ({'end_stops': 1.0}, 'end_stops must be a pair'),
    ({'initial_angle': 2.0}, 'initial_angle must lie within the end stops'),
    ({'force_model': 'servo'}, r"force_model must be one of \('valve_chamber', 'rate_limited'\)"),
    ({'force_loop_factory': 3}, 'force_loop_factory must be callable'),
    ({'force_loop_factory': object}, r'must return objects with advance\(\), reset\(\)'),
    ({'max_substep': 5e-3}, 'max_substep must be <= 0.001 s'),
    ({'max_substep': 0.0}, 'max_substep must be > 0'),
    ({'geometry': (1.0, 0.05, 0.2)}, 'geometry must be a Geometry'),
    ({'disturbance': 'step'}, 'disturbance must be a Disturbance'),
    ({'seed': 1.5}, 'seed must be an int or None'),
    ({'force_loop_options': {'bulk_modulus': -1.0}}, 'bulk_modulus must be > 0'),
])
def test_constructor_rejects_bad_parameters(options, match):
    with pytest.raises(ValueError, match=match):
        JointPlant(**options)


@pytest.mark.parametrize(('args', 'match'), [
    (('constant', math.nan), 'disturbance.magnitude must be finite'),
    (('gust', 1.0), r"disturbance.kind must be one of \('none', 'constant', 'step', 'sine'\)"),
    (('sine', 1.0, 0.0, 0.0), 'disturbance.frequency_hz must be > 0'),
    (('step', 1.0, -1.0), 'disturbance.start_time must be >= 0'),
])
def test_disturbance_rejects_bad_parameters(args, match):
    with pytest.raises(PlantError, match=match):
        Disturbance(*args)


@pytest.mark.parametrize(('args', 'match'), [
    ((math.nan, 0.0, PERIOD), 'force_command_1 must be finite'),
    ((0.0, None, PERIOD), 'force_command_2 must be a number'),
    ((0.0, 0.0, 0.0), 'period must be > 0'),
    ((0.0, 0.0, -PERIOD), 'period must be > 0'),
])
def test_advance_rejects_bad_inputs(args, match):
    with pytest.raises(PlantError, match=match):
        JointPlant().advance(*args)


@pytest.mark.parametrize(('call', 'args', 'match'), [
    ('set_sensor_fault', ('rho_3', 'bias', 1.0), 'sensor must be one of'),
    ('set_sensor_fault', ('rho_1', 'frozen'), r"sensor fault mode must be one of \('none', "),
    ('set_sensor_fault', ('rho_1', 'noise', -1.0), r'magnitude \(noise std\) must be >= 0'),
    ('set_sensor_fault', ('rho_1', 'lag', 0.0), r'magnitude \(lag time constant, s\) must be >'),
    ('set_sensor_fault', ('rho_1', 'bias', math.inf), 'sensor fault magnitude must be finite'),
    ('set_actuator_fault', (3, 'zero'), r'actuator must be one of \(1, 2\)'),
    ('set_actuator_fault', (True, 'zero'), r'actuator must be one of \(1, 2\)'),
    ('set_actuator_fault', (1, 'leak'), r"actuator fault mode must be one of \('none', 'stuck'"),
    ('set_actuator_fault', (1, 'fraction', 1.5), r'magnitude \(fraction\) must lie in \[0, 1\]'),
    ('reset', (3.0,), 'initial_angle must lie within the end stops'),
    ('reset', (0.5, math.nan), 'initial_velocity must be finite'),
])
def test_fault_and_reset_settings_are_validated(call, args, match):
    plant = JointPlant()
    with pytest.raises(PlantError, match=match):
        getattr(plant, call)(*args)
