"""
The experiment's scenarios: named groups of runs, each a fixed set of node parameters.

Scenarios never change to make a claim pass: their parameters are fixed here and documented
in the summary (``experiment_summary``); ``experiment`` runs them over the real nodes.
"""

from dataclasses import dataclass, field
from pathlib import Path

import yaml

NODES = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator',
         'reference_generator')
LAW_NAMES = {'pd': 'PD', 'pid': 'PID', 'hinf': 'H-infinity', 'mixsyn': 'mixsyn'}


@dataclass(frozen=True)
class Reference:
    """The reference_generator settings of a run (profile and its parameters)."""

    profile: str
    offset: float = 0.785
    amplitude: float = 0.3
    frequency_hz: float = 0.5
    duration: float = 1.0

    def params(self):
        """Return the reference_generator parameters."""
        return {'profile': self.profile, 'offset': self.offset, 'amplitude': self.amplitude,
                'frequency_hz': self.frequency_hz, 'duration': self.duration}

    def describe(self):
        """Return a one-line description."""
        if self.profile == 'smooth_move':
            return (f'minimum-jerk step of {self.amplitude:g} rad over {self.duration:g} s '
                    f'from {self.offset:g} rad')
        if self.profile == 'sine':
            return (f'sine of {self.amplitude:g} rad at {self.frequency_hz:g} Hz about '
                    f'{self.offset:g} rad')
        return f'{self.profile} (offset {self.offset:g} rad, amplitude {self.amplitude:g} rad)'

    @property
    def is_step(self):
        """Return True for step-like profiles (a settling time is defined)."""
        return self.profile in ('step', 'smooth_move')

    @property
    def steady_from(self):
        """Return the end of the first period of a sine (s), else None."""
        return 1.0 / self.frequency_hz if self.profile == 'sine' else None


# Paper scenarios **[estimate]**: the paper's trajectories are not published; physics.md suggests
# a 0.3-0.5 rad smooth step or a 0.3 rad sine at 0.5-2 Hz around 45 deg.  The smooth step was
# chosen (a "joint angle response" as Figures 5 and 6 show, and a settling time is defined).
PAPER_REFERENCE = Reference('smooth_move', offset=0.785, amplitude=0.3, duration=0.5)
# Allocation scenario: physics.md's demanding case, 0.3 rad at 2 Hz (about 34 N m of inertial
# torque at I = 0.71, near the attainable 25-41 N m).  The sine starts with a velocity step of
# 3.77 rad/s at 45 deg (where |j_1| = |j_2| and every allocation gives the same forces), so the
# peak force is also reported after the first period.
TORQUE_REFERENCE = Reference('sine', offset=0.785, amplitude=0.3, frequency_hz=2.0)
PAPER_DURATION = 4.0  # s of simulated time
ALLOCATION_DURATION = 3.0  # s (6 periods)
QUICK_DURATION = 1.5  # s, --quick (tests)


@dataclass(frozen=True)
class RunSpec:
    """One run: the plant inertia, the controller, the allocation and the reference."""

    name: str
    law: str
    inertia: float
    inertia_estimate: float
    reference: Reference
    duration: float
    allocation: str = 'two_norm'
    blend_weight: float = 0.5
    preload_force: float = 0.0
    acceleration_feedforward: bool = True

    def node_params(self):
        """Return {node: {parameter: value}}: this run's layer over the configuration files."""
        return {
            'hydraulic_plant': {'inertia': float(self.inertia)},
            'joint_controller': {'controller_type': self.law,
                                 'inertia_estimate': float(self.inertia_estimate),
                                 'acceleration_feedforward': self.acceleration_feedforward},
            'force_allocator': {'mode': self.allocation,
                                'blend_weight': float(self.blend_weight),
                                'preload_force': float(self.preload_force)},
            'reference_generator': self.reference.params(),
        }

    def allocation_label(self):
        """Return the allocation as shown in the summary."""
        if self.allocation == 'blend':
            return f'blend {self.blend_weight:g}'
        if self.allocation == 'preload':
            return f'preload {self.preload_force:g} N'
        return self.allocation

    def describe(self):
        """Return the cells 'law', 'I', 'I_hat', 'allocation' of the summary table."""
        return {'law': LAW_NAMES[self.law], 'I': self.inertia, 'I_hat': self.inertia_estimate,
                'allocation': self.allocation_label()}

    def title(self):
        """Return a one-line title for progress lines and figures."""
        ff = ', accel. feedforward' if self.acceleration_feedforward else ''
        return (f'{LAW_NAMES[self.law]}, I = {self.inertia:g}, I_hat = '
                f'{self.inertia_estimate:g}{ff}, {self.allocation_label()}')


@dataclass(frozen=True)
class Scenario:
    """A named group of runs."""

    name: str
    summary: str
    runs: tuple = field(default_factory=tuple)


def _paper_run(name, law, inertia, inertia_estimate):
    return RunSpec(name, law, inertia, inertia_estimate, PAPER_REFERENCE, PAPER_DURATION)


def _allocation_run(mode, **options):
    return RunSpec(f'allocation-{mode}', 'pid', 0.71, 0.71, TORQUE_REFERENCE,
                   ALLOCATION_DURATION, allocation=mode, **options)


SCENARIOS = {scenario.name: scenario for scenario in (
    Scenario('paper-fig5', 'Figure 5: PID, overestimated inertia (I = 0.36, I_hat = 0.71)',
             (_paper_run('paper-fig5', 'pid', 0.36, 0.71),)),
    Scenario('paper-fig6', 'Figure 6: H-infinity lead, overestimated inertia (I = 0.36, '
             'I_hat = 0.71)', (_paper_run('paper-fig6', 'hinf', 0.36, 0.71),)),
    Scenario('paper-underestimated', 'Section 5: underestimated inertia (I = 0.71, '
             'I_hat = 0.2), PID and H-infinity lead',
             (_paper_run('paper-underestimated-pid', 'pid', 0.71, 0.2),
              _paper_run('paper-underestimated-hinf', 'hinf', 0.71, 0.2))),
    Scenario('nominal', 'Nominal inertia (I = I_hat = 0.71): PD, PID and H-infinity lead',
             tuple(_paper_run(f'nominal-{law}', law, 0.71, 0.71)
                   for law in ('pd', 'pid', 'hinf'))),
    Scenario('mixsyn', 'Beyond the paper: the synthesized mixsyn controller in the '
             "paper's three cases (overestimated, underestimated, nominal inertia)",
             (_paper_run('paper-overestimated-mixsyn', 'mixsyn', 0.36, 0.71),
              _paper_run('paper-underestimated-mixsyn', 'mixsyn', 0.71, 0.2),
              _paper_run('nominal-mixsyn', 'mixsyn', 0.71, 0.71))),
    Scenario('allocation', 'Allocation modes on PID nominal under a large-torque sine: '
             '2-norm, infinity-norm, blend 0.5, 2-norm + 100 N preload',
             (_allocation_run('two_norm'), _allocation_run('inf_norm'),
              _allocation_run('blend', blend_weight=0.5),
              _allocation_run('preload', preload_force=100.0))),
)}


# -- parameters of a run -------------------------------------------------------------------
def config_files():
    """Return the installed config/dualjoint.yaml and config/lockstep.yaml."""
    from ament_index_python.packages import get_package_share_directory
    share = Path(get_package_share_directory('dualjoint_ros')) / 'config'
    return share / 'dualjoint.yaml', share / 'lockstep.yaml'


def merged_parameters(files, layer):
    """Return {node: {parameter: value}} as the nodes see it: files in order, then layer."""
    merged = {name: {} for name in NODES}
    documents = [yaml.safe_load(Path(path).read_text()) for path in files]
    documents.append({node: {'ros__parameters': values} for node, values in layer.items()})
    for document in documents:
        for key, block in (document or {}).items():
            values = (block or {}).get('ros__parameters', {})
            for node in (NODES if key == '/**' else (key,)):
                if node in merged:
                    merged[node].update(values)
    return merged
