"""
Analysis of one experiment run: bag -> samples -> metrics, the paper's claims, CSV/PNG/Markdown.

Used by the ``experiment`` executable (``dualjoint_ros.tools.experiment``).  The bag is read
with rosbags (Jazzy type store).  A *sample* is one plant sample (one joint/true_state stamp):
the true angle gamma, the reference gamma_des evaluated at that stamp from the latest
joint/reference preview that starts at or before it (exact at the preview's grid points, as the
controller evaluates it), and the commands that answer that sample (same header stamp, safe
outputs excluded): the torque tau of joint/effort_command and the forces f_1, f_2 of
actuators/force_command.  The internal force is the null-space component n . f of the commanded
forces, n the unit vector of eq. (10) at the sample's (true) gamma.

The metrics and the claims logic are plain functions of plain values, tested on synthetic data.
"""

import csv
from dataclasses import dataclass
import math
from pathlib import Path

from dualjoint_ros.core.allocation import null_space_unit
from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.metrics import rms, SATURATION_FRACTION, settling_time, tracking_summary
from dualjoint_ros.core.reference_track import ReferenceTimeline
from msg_adapters import (
    effort_from_msg,
    force_command_from_msg,
    is_safe_output,
    joint_reading_from_msg,
    MessageError,
    reference_from_msg,
    stamp_to_ns,
)

__all__ = [
    'AnalysisError',
    'CLAIMS',
    'CSV_COLUMNS',
    'Claim',
    'MARGINAL',
    'PEAK_MARGIN',
    'SATURATION_FRACTION',
    'SETTLE_FRACTION',
    'SIGNIFICANT_RATIO',
    'Sample',
    'TORQUE_LIMIT_TOLERANCE',
    'claims_markdown',
    'evaluate_claims',
    'internal_force',
    'plot_run',
    'read_bag',
    'run_metrics',
    'samples_from_messages',
    'summary_row',
    'SUMMARY_COLUMNS',
    'write_csv',
]

SETTLE_FRACTION = 0.02  # settling band: 2 % of the step amplitude
TORQUE_LIMIT_TOLERANCE = 1e-9  # N m: |tau| >= torque_limit - this counts as a limit hit
SIGNIFICANT_RATIO = 2.0  # claim (b): "deteriorates significantly" = RMS error at least doubled
PEAK_MARGIN = 0.01  # claims (c), (d): a mode is lower only if lower by more than 1 %
MARGINAL = 0.10  # claims (a), (e): an RMS error lower by less than 10 % holds only marginally
NS = 1_000_000_000
LIMIT_SCALE_FRACTION = 0.5  # force panel: full +/- limit scale from this fraction of the limit

CSV_COLUMNS = ('time_s', 'gamma_des_rad', 'gamma_rad', 'error_rad', 'force_command_1_n',
               'force_command_2_n', 'torque_command_nm', 'internal_force_n')
LOOP_TOPICS = ('/joint/true_state', '/joint/reference', '/actuators/force_command',
               '/joint/effort_command')


class AnalysisError(ValueError):
    """A bag or a set of samples cannot be analysed (names what is missing or wrong)."""


@dataclass(frozen=True, slots=True)
class Sample:
    """One plant sample: time (s), gamma_des, gamma, error (rad), f_1, f_2 (N), tau (N m), n.f."""

    time_s: float
    gamma_des: float
    gamma: float
    error: float
    force_1: float
    force_2: float
    torque: float
    internal: float


def internal_force(geometry, gamma, force_1, force_2):
    """Return the null-space (internal, non-working) component n . f in N, n of eq. (10)."""
    j_1, j_2 = geometry.jacobian(gamma)
    n_1, n_2 = null_space_unit(j_1, j_2, gamma)
    return n_1 * force_1 + n_2 * force_2


# -- bag ----------------------------------------------------------------------------------------
def read_bag(path):
    """
    Return the bag's loop messages: {topic: [(receive stamp ns, message), ...]} in file order.

    Messages are deserialised with the rosbags Jazzy type store; the loop topics must be there.
    Also holds '/diagnostics' (possibly empty).
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    typestore = get_typestore(Stores.ROS2_JAZZY)
    messages = {topic: [] for topic in (*LOOP_TOPICS, '/diagnostics', '/clock')}
    with Reader(Path(path)) as reader:
        connections = [c for c in reader.connections if c.topic in messages]
        for connection, stamp, raw in reader.messages(connections=connections):
            messages[connection.topic].append(
                (stamp, typestore.deserialize_cdr(raw, connection.msgtype)))
    empty = [topic for topic in LOOP_TOPICS if not messages[topic]]
    if empty:
        raise AnalysisError(f'bag {path}: no messages on {", ".join(empty)}')
    return messages


def _first_by_stamp(entries, read):
    """Return {header stamp ns: read(msg)} keeping the first message of each stamp."""
    values = {}
    for _, msg in entries:
        if is_safe_output(msg):
            continue
        try:
            stamp = stamp_to_ns(msg.header.stamp)
            value = read(msg)
        except MessageError:
            continue
        values.setdefault(stamp, value)
    return values


def samples_from_messages(messages, geometry, end_ns, period_ns):
    """
    Return (samples, missing): the joined samples with 0 < stamp <= end_ns, sorted by stamp.

    missing counts the plant samples of that window (one every period_ns from period_ns on)
    that are not complete in the bag: no true_state, no covering reference, no torque or no
    force command (they are left out).  Stamps of repeated samples (a lockstep plant
    re-sends its first sample until the loop answers) count once.
    """
    truth = _first_by_stamp(messages['/joint/true_state'],
                            lambda msg: float(joint_reading_from_msg(msg).gamma))
    torques = _first_by_stamp(messages['/joint/effort_command'],
                              lambda msg: float(effort_from_msg(msg).tau))
    forces = _first_by_stamp(messages['/actuators/force_command'], force_command_from_msg)
    reference = ReferenceTimeline(
        _first_by_stamp(messages['/joint/reference'], reference_from_msg).values())
    samples = []
    for stamp in sorted(s for s in truth if 0 < s <= end_ns):
        point = reference.at(stamp)
        if point is None or stamp not in torques or stamp not in forces:
            continue
        desired = float(point.position)
        gamma = truth[stamp]
        f_1, f_2 = float(forces[stamp].force_1), float(forces[stamp].force_2)
        samples.append(Sample(stamp / NS, desired, gamma, desired - gamma, f_1, f_2,
                              torques[stamp], internal_force(geometry, gamma, f_1, f_2)))
    expected = end_ns // period_ns
    return samples, expected - len(samples)


def last_diagnostics(messages, node_suffix):
    """Return the key/values of the last /diagnostics status whose name ends with node_suffix."""
    values = {}
    for _, msg in messages.get('/diagnostics', ()):
        for status in msg.status:
            if status.name.endswith(node_suffix):
                values = {kv.key: kv.value for kv in status.values}
    return values


# -- metrics ------------------------------------------------------------------------------------
def run_metrics(samples, force_limit, torque_limit, step_target=None, step_amplitude=None,
                steady_from=None):
    """
    Return the summary figures of one run (SI units) from its samples.

    rms_error, max_error (rad); settling_time (s, only with step_target: the first time after
    which |step_target - gamma| stays within SETTLE_FRACTION |step_amplitude|; None if it never
    does); peak_force = max |f_i| (N); peak_force_steady: the same over t >= steady_from (only
    with steady_from); saturation_time (s, either force within 0.5 % of force_limit);
    torque_limit_hits (samples with |tau| at torque_limit); internal_rms (N, RMS of n . f);
    peak_force_norm = max sqrt(f_1^2 + f_2^2) (N); samples.
    """
    if not samples:
        raise AnalysisError('run_metrics needs at least one sample')
    times = [s.time_s for s in samples]
    summary = tracking_summary(times, [s.error for s in samples],
                               [s.force_1 for s in samples], [s.force_2 for s in samples],
                               force_limit)
    settle = None
    if step_target is not None:
        band = SETTLE_FRACTION * abs(step_amplitude)
        settle = settling_time(times, [step_target - s.gamma for s in samples], band)
    steady = None
    if steady_from is not None:
        steady = max((max(abs(s.force_1), abs(s.force_2)) for s in samples
                      if s.time_s >= steady_from), default=None)
    hits = sum(1 for s in samples if abs(s.torque) >= torque_limit - TORQUE_LIMIT_TOLERANCE)
    return {
        'rms_error': summary['rms_error_rad'],
        'max_error': summary['max_error_rad'],
        'settling_time': settle,
        'peak_force': summary['peak_force_n'],
        'peak_force_steady': steady,
        'saturation_time': summary['saturation_time_s'],
        'torque_limit_hits': hits,
        'internal_rms': rms([s.internal for s in samples]),
        'peak_force_norm': max(math.hypot(s.force_1, s.force_2) for s in samples),
        'samples': len(samples),
    }


# -- claims -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Claim:
    """One claim of the paper and its verdict in this simulation, with the numbers behind it."""

    key: str
    statement: str
    verdict: str  # 'holds', 'holds marginally', 'does not hold' or 'not evaluated'
    evidence: str


CLAIMS = {
    'a': ('Section 5: with overestimated inertia (I = 0.36, I_hat = 0.71) the H-infinity lead '
          'tracks better than the PID', ('paper-fig5', 'paper-fig6')),
    'b': ('Section 5: the PID deteriorates significantly with underestimated inertia '
          '(I = 0.71, I_hat = 0.2) compared with nominal (I = I_hat = 0.71)',
          ('paper-underestimated-pid', 'nominal-pid')),
    'c': ('Sections 3.2, 6: the minimum infinity-norm allocation lowers the peak actuator force',
          ('allocation-two_norm', 'allocation-inf_norm')),
    'd': ('Sections 3.1, 6: the minimum 2-norm allocation lowers the internal force',
          ('allocation-two_norm', 'allocation-inf_norm')),
    'e': ('Section 6: the PID is not as robust as the H-infinity lead to bad inertia estimates '
          '(underestimated: I = 0.71, I_hat = 0.2)',
          ('paper-underestimated-pid', 'paper-underestimated-hinf')),
    'f': ('Beyond the paper: the synthesized mixsyn controller has a lower worst-case '
          "RMS error over the paper's three inertia cases (I / I_hat = 0.507, 1, 3.55) than both "
          'the PID and the H-infinity lead',
          ('paper-fig5', 'paper-underestimated-pid', 'nominal-pid', 'paper-fig6',
           'paper-underestimated-hinf', 'nominal-hinf', 'paper-overestimated-mixsyn',
           'paper-underestimated-mixsyn', 'nominal-mixsyn')),
}
# Runs of each law in the three inertia cases of claim (f): overestimated, underestimated, nominal.
MIXSYN_CASES = {
    'PID': ('paper-fig5', 'paper-underestimated-pid', 'nominal-pid'),
    'H-infinity': ('paper-fig6', 'paper-underestimated-hinf', 'nominal-hinf'),
    'mixsyn': ('paper-overestimated-mixsyn', 'paper-underestimated-mixsyn', 'nominal-mixsyn'),
}


def _mrad(value):
    return f'{1e3 * value:.3f} mrad'


def _lower(value, other):
    """Return True if value is lower than other by more than PEAK_MARGIN (relative)."""
    return value < (1.0 - PEAK_MARGIN) * other


def _better(value, other):
    """Return the verdict of 'value is lower than other' with the MARGINAL band."""
    if value >= other:
        return 'does not hold'
    return 'holds marginally' if value > (1.0 - MARGINAL) * other else 'holds'


def _compare_laws(hinf, pid):
    ratio = hinf['rms_error'] / pid['rms_error']
    return _better(hinf['rms_error'], pid['rms_error']), (
        f"RMS error H-infinity {_mrad(hinf['rms_error'])} vs PID {_mrad(pid['rms_error'])} "
        f"({100.0 * (ratio - 1.0):+.1f} %); max error {_mrad(hinf['max_error'])} vs "
        f"{_mrad(pid['max_error'])}")


def _claim_a(m):
    return _compare_laws(m['paper-fig6'], m['paper-fig5'])


def _claim_b(m):
    bad, nominal = m['paper-underestimated-pid'], m['nominal-pid']
    ratio = bad['rms_error'] / nominal['rms_error']
    return 'holds' if ratio >= SIGNIFICANT_RATIO else 'does not hold', (
        f"PID RMS error {_mrad(bad['rms_error'])} with I_hat = 0.2 vs "
        f"{_mrad(nominal['rms_error'])} nominal (ratio {ratio:.2f}; 'significantly' taken as "
        f">= {SIGNIFICANT_RATIO:g}); max error {_mrad(bad['max_error'])} vs "
        f"{_mrad(nominal['max_error'])}")


def _peak(metrics):
    steady = metrics['peak_force_steady']
    return metrics['peak_force'] if steady is None else steady


def _claim_c(m):
    two, inf = m['allocation-two_norm'], m['allocation-inf_norm']
    holds = _lower(_peak(inf), _peak(two))
    return 'holds' if holds else 'does not hold', (
        f'peak max abs(f_i) after the first period: infinity-norm {_peak(inf):.1f} N vs '
        f'2-norm {_peak(two):.1f} N ({100.0 * (_peak(inf) / _peak(two) - 1.0):+.1f} %); over '
        f'the whole run {inf["peak_force"]:.1f} N vs {two["peak_force"]:.1f} N')


def _claim_d(m):
    two = m['allocation-two_norm']
    others = {name.split('-', 1)[1]: value for name, value in m.items()
              if name.startswith('allocation-') and name != 'allocation-two_norm'}
    holds = all(_lower(two['internal_rms'], other['internal_rms'])
                for other in others.values())
    listed = ', '.join(f'{mode} {value["internal_rms"]:.2f} N' for mode, value in others.items())
    return 'holds' if holds else 'does not hold', (
        f'internal force RMS 2-norm {two["internal_rms"]:.2f} N vs {listed}')


def _claim_e(m):
    return _compare_laws(m['paper-underestimated-hinf'], m['paper-underestimated-pid'])


def _claim_f(m):
    worst = {law: max((m[name] for name in names), key=lambda r: r['rms_error'])
             for law, names in MIXSYN_CASES.items()}
    others = min(worst['PID']['rms_error'], worst['H-infinity']['rms_error'])
    nominal = {law: m[names[2]] for law, names in MIXSYN_CASES.items()}
    worst_text = ', '.join(f"{law} {_mrad(worst[law]['rms_error'])}" for law in worst)
    nominal_text = ', '.join(
        f"{law} {_mrad(nominal[law]['rms_error'])} / {nominal[law]['peak_force']:.1f} N"
        for law in nominal)
    return _better(worst['mixsyn']['rms_error'], others), (
        f'worst RMS error over the three cases: {worst_text}; cost, nominal RMS error / peak '
        f'force: {nominal_text}')


_CHECKS = {'a': _claim_a, 'b': _claim_b, 'c': _claim_c, 'd': _claim_d, 'e': _claim_e,
           'f': _claim_f}


def evaluate_claims(metrics):
    """
    Return one Claim per entry of CLAIMS from {run name: run_metrics(...)}.

    A claim whose runs are not all in metrics is 'not evaluated'.  Criteria: (a), (e) lower RMS
    error ('holds marginally' if lower by less than MARGINAL); (b) RMS error ratio >=
    SIGNIFICANT_RATIO; (c) peak max |f_i| (after the first period where the run defines one)
    lower by more than PEAK_MARGIN; (d) internal force RMS of the 2-norm lower than that of
    every other allocation run by more than PEAK_MARGIN; (f) mixsyn's largest RMS error of the
    three inertia cases lower than the PID's and the lead's ('holds marginally' within
    MARGINAL).
    """
    claims = []
    for key, (statement, needed) in CLAIMS.items():
        absent = [name for name in needed if name not in metrics]
        if absent:
            claims.append(Claim(key, statement, 'not evaluated',
                                f'needs the run(s) {", ".join(absent)}'))
            continue
        verdict, evidence = _CHECKS[key](metrics)
        claims.append(Claim(key, statement, verdict, evidence))
    return claims


def claims_markdown(claims, explanations=None):
    """Return the Markdown list of the claims' verdicts, with an explanation where given."""
    explanations = explanations or {}
    lines = []
    for claim in claims:
        lines.append(f'- **({claim.key}) {claim.statement}: {claim.verdict.upper()}.** '
                     f'{claim.evidence}.')
        if claim.key in explanations:
            lines.append(f'  {explanations[claim.key]}')
    return '\n'.join(lines)


# -- outputs ------------------------------------------------------------------------------------
SUMMARY_COLUMNS = ('run', 'law', 'I', 'I_hat', 'allocation', 'samples', 'RMS error (mrad)',
                   'max error (mrad)', 'settling (s)', 'peak force (N)',
                   'peak force after 1st period (N)', 'saturation (s)', 'torque-limit hits',
                   'internal force RMS (N)', 'peak abs(f) (N)')


def _optional(value, digits):
    return '-' if value is None else f'{value:.{digits}f}'


def summary_row(name, description, metrics, settles=False):
    """
    Return the summary table's row of one run as a list of cells (SUMMARY_COLUMNS).

    description holds 'law', 'I', 'I_hat', 'allocation'.  A step run that never settles shows
    'not settled'; a run without a step shows '-'.
    """
    settle = metrics['settling_time']
    settle_cell = (_optional(settle, 3) if settle is not None or not settles
                   else 'not settled')
    return [name, description['law'], f"{description['I']:g}", f"{description['I_hat']:g}",
            description['allocation'], str(metrics['samples']),
            f"{1e3 * metrics['rms_error']:.3f}", f"{1e3 * metrics['max_error']:.3f}",
            settle_cell, f"{metrics['peak_force']:.1f}",
            _optional(metrics['peak_force_steady'], 1), f"{metrics['saturation_time']:.3f}",
            str(metrics['torque_limit_hits']), f"{metrics['internal_rms']:.2f}",
            f"{metrics['peak_force_norm']:.1f}"]


def markdown_table(columns, rows):
    """Return a Markdown table."""
    lines = ['| ' + ' | '.join(columns) + ' |', '|' + '---|' * len(columns)]
    lines += ['| ' + ' | '.join(row) + ' |' for row in rows]
    return '\n'.join(lines)


def write_csv(path, samples):
    """Write the samples to a CSV file (CSV_COLUMNS, full float precision)."""
    with open(path, 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(CSV_COLUMNS)
        for s in samples:
            writer.writerow([repr(v) for v in (s.time_s, s.gamma_des, s.gamma, s.error,
                                               s.force_1, s.force_2, s.torque, s.internal)])


def plot_run(path, title, samples, force_limit, dpi=80):
    """
    Write the run's figure (PNG): gamma_des and gamma; the tracking error; f_1, f_2 and the limits.

    Three panels over simulated time, matplotlib's Agg canvas (no display needed).  The force
    panel shows +/- force_limit when the forces reach LIMIT_SCALE_FRACTION of it; otherwise it
    zooms on the forces and states the peak as a fraction of the limit.
    """
    from matplotlib.figure import Figure

    t = [s.time_s for s in samples]
    figure = Figure(figsize=(8.0, 7.0), dpi=dpi)
    angle, error, force = figure.subplots(3, 1, sharex=True)
    angle.plot(t, [s.gamma_des for s in samples], 'k--', lw=1.2, label='gamma_des')
    angle.plot(t, [s.gamma for s in samples], 'C0', lw=1.2, label='gamma')
    angle.set_ylabel('angle (rad)')
    angle.legend(loc='best', fontsize='small')
    angle.set_title(title, fontsize='medium')
    error.plot(t, [1e3 * s.error for s in samples], 'C3', lw=1.0)
    error.set_ylabel('error (mrad)')
    force.plot(t, [s.force_1 for s in samples], 'C0', lw=1.0, label='f_1 commanded')
    force.plot(t, [s.force_2 for s in samples], 'C1', lw=1.0, label='f_2 commanded')
    peak = max(max(abs(s.force_1), abs(s.force_2)) for s in samples)
    full_scale = peak >= LIMIT_SCALE_FRACTION * force_limit
    span = 1.1 * (force_limit if full_scale else max(peak, 1.0))
    if full_scale:
        for limit in (force_limit, -force_limit):
            force.axhline(limit, color='k', ls=':', lw=1.0)
    note = (f'commanded forces; limit +/-{force_limit:g} N '
            f'({"dotted" if full_scale else "off scale"}); peak {peak:.1f} N = '
            f'{100.0 * peak / force_limit:.1f} % of it')
    force.set_title(note, fontsize='small')
    force.set_ylim(-span, span)
    force.set_ylabel('force (N)')
    force.set_xlabel('simulated time (s)')
    force.legend(loc='best', fontsize='small')
    for axes in (angle, error, force):
        axes.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, format='png')
    return Path(path)


def geometry_of(params):
    """Return the Geometry of a merged parameter dict (geometry.psi, .r, .k)."""
    return Geometry(params['geometry.psi'], params['geometry.r'], params['geometry.k'])
