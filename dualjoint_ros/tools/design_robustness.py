"""
Controller design, robustness to the load inertia: the sweep of I / I_hat, linear and simulated.

The linear part uses ``loop_margins`` with G = 1 / (I s^2) and the actuator lag, and bisects
each design's stability boundary; the nonlinear part runs ``closed_loop.simulate`` (the nodes'
stages chained in process) at a few inertias and the paper's two mismatch experiments.
Sections and figure of the design report (``design_report``).  No rclpy.
"""


import math
from pathlib import Path

import numpy as np

from dualjoint_ros.core.closed_loop import simulate
from dualjoint_ros.core.control_design import (
    actuator_lag,
    loop_margins,
    plant_model,
)
from dualjoint_ros.core.control_law import (
    DEFAULT_OMEGA_A,
    DEFAULT_PD_POLE,
    DEFAULT_PID_POLE,
)
from dualjoint_ros.core.trajectory import ReferenceProfile
from dualjoint_ros.tools.design_margins import (
    COLOURS,
    CONTROLLER_TYPES,
    DesignReportError,
    designs,
)

ROBUSTNESS_FIGURE_NAME = 'robustness.png'
# True inertia over its estimate: the linear sweep (log grid) and the simulated points.
SWEEP_RATIOS = tuple(float(r) for r in np.logspace(-1.0, 1.0, 41))
SIMULATION_RATIOS = (0.1, 0.3, 1.0, 3.0, 10.0)
# The paper's two mismatch experiments (section 5): (true I, estimate I_hat) in kg m^2.
PAPER_EXPERIMENTS = ((0.36, 0.71), (0.71, 0.2))
SIMULATION_DURATION = 4.0  # s
SETTLED_FROM = 1.0  # s: the settled RMS leaves out the start transient before this time
# Bisection of the stability boundary: search I / I_hat within these factors of 1.
_BOUNDARY_SEARCH = (1e-3, 1e3)
_BOUNDARY_STEPS = 40
# loop_margins' grid only shapes |S| and ||S W||; margins and stability come from polynomials.
_MARGIN_OMEGA = np.logspace(-2.0, 4.0, 61)


def sweep_reference():
    """Return the sweep's reference: a sine of 0.2 rad at 0.5 Hz about 0.785 rad **[estimate]**."""
    return ReferenceProfile('sine', offset=0.785, amplitude=0.2, frequency_hz=0.5)


def robustness_sweep(inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE, pid_pole=DEFAULT_PID_POLE,
                     omega_a=DEFAULT_OMEGA_A, lag_hz=50.0, ratios=SWEEP_RATIOS):
    """
    Return one row per design and I / I_hat: the linear loop with G = 1 / (I s^2).

    Each row: 'controller', 'ratio' (I / I_hat), 'inertia' (I), and from ``loop_margins``
    with the first-order actuator lag 'stable', 'phase_margin_deg', 'gain_margin_db',
    'crossover_rad_s', and without it 'stable_no_lag', 'phase_margin_no_lag_deg'.  Rows come
    design by design (PD, PID, H-infinity), ratios in the given order.
    """
    lag = actuator_lag(lag_hz)
    rows = []
    for name, controller in designs(inertia_estimate, pd_pole, pid_pole, omega_a).items():
        for ratio in ratios:
            plant = plant_model(ratio * inertia_estimate)
            with_lag = loop_margins(controller, plant, lag, omega=_MARGIN_OMEGA)
            without = loop_margins(controller, plant, omega=_MARGIN_OMEGA)
            rows.append({
                'controller': name, 'ratio': float(ratio),
                'inertia': float(ratio * inertia_estimate),
                'stable': with_lag['stable'],
                'phase_margin_deg': with_lag['phase_margin_deg'],
                'gain_margin_db': with_lag['gain_margin_db'],
                'crossover_rad_s': with_lag['crossover_rad_s'],
                'stable_no_lag': without['stable'],
                'phase_margin_no_lag_deg': without['phase_margin_deg'],
            })
    return rows


def stability_boundaries(controller_tf, inertia_estimate, lag_tf=None):
    """
    Return (low, high): the I / I_hat where the linear loop C G (lag) loses stability.

    Bisection on log(I / I_hat) from the nominal I = I_hat (which must be stable, else
    DesignReportError) outwards, within 1e-3 .. 1e3; a side that is stable at the end of that
    range is None.  It assumes the stable set is one interval (the 41-point sweep shows no
    other pattern for these designs).  The returned value is the last stable ratio found
    (relative accuracy about 1e-11).
    """
    def stable(log_ratio):
        plant = plant_model(math.exp(log_ratio) * inertia_estimate)
        return loop_margins(controller_tf, plant, lag_tf, omega=_MARGIN_OMEGA)['stable']

    if not stable(0.0):
        raise DesignReportError(
            'stability_boundaries needs a loop that is stable at I = I_hat')
    bounds = []
    for limit in _BOUNDARY_SEARCH:
        inside, outside = 0.0, math.log(limit)
        if stable(outside):
            bounds.append(None)
            continue
        for _ in range(_BOUNDARY_STEPS):
            middle = 0.5 * (inside + outside)
            if stable(middle):
                inside = middle
            else:
                outside = middle
        bounds.append(math.exp(inside))
    return tuple(bounds)


def _simulation_row(name, inertia, inertia_estimate, reference, duration, settings):
    """Run simulate() for one design and inertia; return its figures as a table row."""
    run = simulate(reference, duration, inertia=inertia, inertia_estimate=inertia_estimate,
                   controller_type=CONTROLLER_TYPES[name], **settings)
    summary = run.summary()
    return {
        'controller': name, 'inertia': inertia, 'inertia_estimate': inertia_estimate,
        'ratio': inertia / inertia_estimate,
        'rms_error_rad': summary['rms_error_rad'],
        'settled_rms_error_rad': run.rms_error(SETTLED_FROM),
        'max_error_rad': summary['max_error_rad'],
        'peak_force_n': summary['peak_force_n'],
        'torque_saturation_time_s': summary['torque_saturation_time_s'],
        'diverged': run.diverged, 'divergence_reason': run.divergence_reason,
        'end_time_s': run.end_time, 'duration_s': duration,
    }


def robustness_simulations(inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE,
                           pid_pole=DEFAULT_PID_POLE, omega_a=DEFAULT_OMEGA_A,
                           ratios=SIMULATION_RATIOS, duration=SIMULATION_DURATION,
                           reference=None):
    """
    Return one row per design and I / I_hat from ``closed_loop.simulate`` (the nodes' chain).

    The reference defaults to ``sweep_reference()``, the plant and everything else to the
    node defaults (valve-chamber force loops, friction, sensor noise, seed 1; acceleration
    feedforward I_hat gamma_ddot_des).  Each row: 'controller', 'ratio', 'inertia',
    'inertia_estimate', 'rms_error_rad' (whole run), 'settled_rms_error_rad' (from 1 s on),
    'max_error_rad', 'peak_force_n', 'torque_saturation_time_s', 'diverged',
    'divergence_reason', 'end_time_s', 'duration_s'.
    """
    reference = sweep_reference() if reference is None else reference
    settings = {'pd_pole': pd_pole, 'pid_pole': pid_pole, 'omega_a': omega_a}
    return [_simulation_row(name, ratio * inertia_estimate, inertia_estimate, reference,
                            duration, settings)
            for name in CONTROLLER_TYPES for ratio in ratios]


def paper_experiments(pd_pole=DEFAULT_PD_POLE, pid_pole=DEFAULT_PID_POLE,
                      omega_a=DEFAULT_OMEGA_A, experiments=PAPER_EXPERIMENTS,
                      duration=SIMULATION_DURATION, reference=None):
    """Return ``robustness_simulations`` rows for the paper's (I, I_hat) experiments."""
    reference = sweep_reference() if reference is None else reference
    settings = {'pd_pole': pd_pole, 'pid_pole': pid_pole, 'omega_a': omega_a}
    return [_simulation_row(name, inertia, estimate, reference, duration, settings)
            for inertia, estimate in experiments for name in CONTROLLER_TYPES]


def _stable_runs(rows, name):
    """Return the (first, last) ratio of each maximal run of stable rows of one design."""
    runs, start, previous = [], None, None
    for row in (r for r in rows if r['controller'] == name):
        if row['stable'] and start is None:
            start = row['ratio']
        if not row['stable'] and start is not None:
            runs.append((start, previous))
            start = None
        previous = row['ratio']
    if start is not None:
        runs.append((start, previous))
    return runs


def _range_text(runs, rows, name):
    """Describe the stable grid points of one design ('all 41 points', '0.1-7.94', ...)."""
    ratios = [r['ratio'] for r in rows if r['controller'] == name]
    if runs == [(ratios[0], ratios[-1])]:
        return f'all {len(ratios)} points ({ratios[0]:.3g}-{ratios[-1]:.3g})'
    if not runs:
        return 'none'
    return ', '.join(f'{low:.3g}-{high:.3g}' for low, high in runs)


def _bound_text(bounds):
    """Describe a stability interval (low, high) of I / I_hat from stability_boundaries."""
    low, high = bounds
    low_text = f'{low:.4g}' if low is not None else f'< {_BOUNDARY_SEARCH[0]:g}'
    high_text = f'{high:.4g}' if high is not None else f'> {_BOUNDARY_SEARCH[1]:g}'
    return f'{low_text} .. {high_text}'


def _rms_cell(row):
    """Format a simulated RMS in mrad, marking a divergent run."""
    text = f'{1e3 * row["rms_error_rad"]:.2f}'
    return f'{text} (diverged at {row["end_time_s"]:.2f} s)' if row['diverged'] else text


def _at(rows, name, ratio):
    """Return the row of one design at the grid ratio nearest to ratio."""
    return min((r for r in rows if r['controller'] == name),
               key=lambda r: abs(math.log(r['ratio'] / ratio)))


def robustness_figure(path, sweep_rows, simulation_rows=None):
    """
    Write the robustness figure: phase margin and simulated RMS against I / I_hat (PNG).

    Top: phase margin with the actuator lag (solid) and without it (dotted), each design's
    unstable range (with lag) shaded in its colour.  Bottom: simulated tracking RMS (log
    scale), divergent runs marked with a cross; without simulation rows it says so.
    """
    from matplotlib.figure import Figure  # Agg canvas, no pyplot state, no display needed

    figure = Figure(figsize=(8.0, 7.0), dpi=100)
    margin_axes, rms_axes = figure.subplots(2, 1, sharex=True)
    colours = dict(zip(CONTROLLER_TYPES, COLOURS, strict=True))
    for name, colour in colours.items():
        rows = [r for r in sweep_rows if r['controller'] == name]
        ratios = [r['ratio'] for r in rows]
        margin_axes.semilogx(ratios, [r['phase_margin_deg'] for r in rows], color=colour,
                             label=f'{name} (with lag)')
        margin_axes.semilogx(ratios, [r['phase_margin_no_lag_deg'] for r in rows], ':',
                             color=colour, label=f'{name} (no lag)')
        for index, row in enumerate(rows):
            if not row['stable']:
                low = ratios[index - 1] if index else ratios[0]
                high = ratios[index + 1] if index + 1 < len(ratios) else ratios[-1]
                margin_axes.axvspan(math.sqrt(low * row['ratio']), math.sqrt(
                    high * row['ratio']), color=colour, alpha=0.15, lw=0)
    margin_axes.axhline(0.0, color='k', lw=0.8)
    margin_axes.set_ylabel('phase margin (deg)')
    margin_axes.set_title('Robustness to the load inertia (shaded: unstable with the lag)')
    margin_axes.grid(True, which='both', alpha=0.3)
    margin_axes.legend(loc='lower left', fontsize='small', ncol=2)
    if simulation_rows:
        for name, colour in colours.items():
            rows = [r for r in simulation_rows if r['controller'] == name]
            rms_axes.loglog([r['ratio'] for r in rows], [r['rms_error_rad'] for r in rows],
                            'o-', color=colour, label=name)
            diverged = [r for r in rows if r['diverged']]
            if diverged:
                rms_axes.loglog([r['ratio'] for r in diverged],
                                [r['rms_error_rad'] for r in diverged], 'kx', ms=10)
        rms_axes.legend(loc='upper center', fontsize='small')
    else:
        rms_axes.set_xscale('log')
        rms_axes.text(0.5, 0.5, 'simulation skipped (--skip-simulation)', ha='center',
                      va='center', transform=rms_axes.transAxes)
    rms_axes.axvline(1.0, color='k', lw=0.8, ls='--')
    rms_axes.set_xlabel('true inertia / estimate, I / I_hat')
    rms_axes.set_ylabel('simulated RMS error (rad)')
    rms_axes.grid(True, which='both', alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, format='png')
    return Path(path)


def robustness_section(sweep_rows, boundaries, simulation_rows=None, experiment_rows=None,
                       figure_name=ROBUSTNESS_FIGURE_NAME, lag_hz=50.0):
    """
    Return the Markdown section of the inertia sweep: stable ranges, RMS, findings.

    boundaries: {name: {'lag': (low, high), 'no_lag': (low, high)}} from
    stability_boundaries.  The findings are written from the numbers, so they follow the
    parameters; where they differ from the paper's claims the text says so.
    """
    names = list(CONTROLLER_TYPES)
    ratios = sorted({r['ratio'] for r in sweep_rows})
    lines = [
        '## Robustness to the load inertia',
        '',
        f'The true inertia I is swept over {ratios[0]:.3g}-{ratios[-1]:.3g} I_hat '
        f'({len(ratios)} log-spaced points) with the controllers designed for I_hat.  Linear '
        f'model: loop_margins of C G with G = 1 / (I s^2) and the {lag_hz:g} Hz first-order '
        'actuator lag (stability from the closed-loop poles; the bisection boundary is the '
        'last stable I / I_hat, searched within 1e-3 .. 1e3).  The sample-and-hold and the '
        'one-sample delay of the digital loop are not in the linear model.',
        '',
        '| controller | stable grid points (with lag) | stable I / I_hat, with lag '
        '| stable I / I_hat, no lag | PM at 0.1 (deg) | PM at 1 (deg) | PM at 10 (deg) |',
        '|---|---|---|---|---|---|---|',
    ]
    for name in names:
        runs = _stable_runs(sweep_rows, name)
        margins = [_at(sweep_rows, name, ratio)['phase_margin_deg'] for ratio in (0.1, 1, 10)]
        lines.append('| ' + ' | '.join([
            name, _range_text(runs, sweep_rows, name), _bound_text(boundaries[name]['lag']),
            _bound_text(boundaries[name]['no_lag'])] + [f'{m:.2f}' for m in margins]) + ' |')
    lines += ['', f'![phase margin and simulated RMS against I / I_hat]({figure_name})', '']
    lines += _linear_findings(sweep_rows, boundaries, lag_hz)
    lines += ['', _real_margin_text(boundaries, lag_hz)]
    if simulation_rows:
        lines += _simulation_tables(simulation_rows, experiment_rows or [], sweep_rows)
        lines += ['', _mixsyn_verdict(simulation_rows, experiment_rows or [])]
    else:
        lines += ['', 'Nonlinear simulation skipped (--skip-simulation).']
    return '\n'.join(lines) + '\n'


def _linear_findings(sweep_rows, boundaries, lag_hz):
    """Return the paragraph that compares the linear sweep with the paper's claims."""
    pid, hinf = boundaries['PID'], boundaries['H-infinity']
    text = []
    pid_no_lag_high = pid['no_lag'][1]
    if pid_no_lag_high is not None:
        text.append(f'Without the lag the PID loses stability at I = {pid_no_lag_high:.4g} '
                    f'I_hat: its loop gain may fall to 1/{pid_no_lag_high:.4g} (gain margin '
                    f'{-20.0 * math.log10(pid_no_lag_high):.2f} dB), the paper\'s "instability '
                    'occurs when the gain is decreased".')
    if hinf['no_lag'] == (None, None):
        text.append('The H-infinity lead is stable for every I without the lag (infinite gain '
                    'margin), as the paper states.')
    text.append(f'With the {lag_hz:g} Hz lag the stable ranges are: PID '
                f'{_bound_text(pid["lag"])}, H-infinity {_bound_text(hinf["lag"])}, PD '
                f'{_bound_text(boundaries["PD"]["lag"])} (I / I_hat).')
    if boundaries['PD']['lag'] == (None, None) and boundaries['PD']['no_lag'] == (None, None):
        text.append('The PD baseline (no integral action) is stable over the whole search range '
                    'with and without the lag.')
    heavier = pid['lag'][1] is not None and (hinf['lag'][1] is None
                                            or hinf['lag'][1] > pid['lag'][1])
    if heavier:
        text.append('For loads heavier than estimated (I > I_hat) this confirms the paper: '
                    'the lead tolerates a wider inertia range than the PID.')
    else:
        text.append('This differs from the paper: for loads heavier than estimated the lead '
                    'does not tolerate a wider range than the PID here.')
    lighter = hinf['lag'][0] is not None and (pid['lag'][0] is None
                                             or pid['lag'][0] < hinf['lag'][0])
    if lighter:
        low_pid = _at(sweep_rows, 'PID', 0.1)['phase_margin_deg']
        low_hinf = _at(sweep_rows, 'H-infinity', 0.1)['phase_margin_deg']
        text.append(f'It differs from the paper for loads lighter than estimated: with the '
                    f'lag the lead goes unstable below {hinf["lag"][0]:.4g} I_hat, where the '
                    f'PID stays stable, and at 0.1 I_hat its phase margin is {low_hinf:.1f} deg '
                    f"against {low_pid:.1f} deg for the PID.  The lead's infinite gain margin "
                    'holds only without the actuator lag; the paper\'s "more robust to '
                    'variations in the joint\'s inertia" holds here in the direction of '
                    'heavier loads.')
    return ['Findings (linear model). ' + '  '.join(text)]


def _symmetric_margin(bounds):
    """Return the largest k with [1/k, k] inside the stable interval (None: beyond 1e3)."""
    low, high = bounds
    factors = [f for f in (None if low is None else 1.0 / low, high) if f is not None]
    return min(factors) if factors else None


def _real_margin_text(boundaries, lag_hz):
    """Return the paragraph on the exact real stability margin over I / I_hat (four laws)."""
    parts = []
    for name, bounds in boundaries.items():
        margin = _symmetric_margin(bounds['lag'])
        margin_text = f'> {_BOUNDARY_SEARCH[1]:g}' if margin is None else f'{margin:.4g}'
        parts.append(f'{name} {_bound_text(bounds["lag"])} (symmetric factor {margin_text})')
    return ('Exact real stability margin.  The inertia enters the loop as one real gain '
            'I_hat / I on the plant, so the structured singular value of this one real '
            'parameter is exactly what the sweep and the bisection measure: the stable set of '
            f'I / I_hat, with the {lag_hz:g} Hz lag, is ' + '; '.join(parts) + '.  The '
            'symmetric factor is the largest k with every I / I_hat in [1/k, k] stable.  It '
            'holds for the linear model only (no sampling, delay or saturation).')


def _mixsyn_verdict(simulation_rows, experiment_rows):
    """Return the paragraph judging mixsyn against the PID and the lead, from the numbers."""
    from dualjoint_ros.core.control_law import MIXSYN_DEFAULTS

    rows = simulation_rows + experiment_rows
    low = MIXSYN_DEFAULTS['mixsyn_inertia_ratio_min'] * (1.0 - 1e-3)
    high = MIXSYN_DEFAULTS['mixsyn_inertia_ratio_max'] * (1.0 + 1e-3)

    def worst(name, inside):
        chosen = [r for r in rows if r['controller'] == name
                  and (not inside or low <= r['ratio'] <= high)]
        return max(chosen, key=lambda r: (r['diverged'], r['rms_error_rad']))

    def cell(row):
        text = f'{1e3 * row["rms_error_rad"]:.1f} mrad at {row["ratio"]:.3g}'
        return text + (' (diverged)' if row['diverged'] else '')

    text = ['Verdict on mixsyn (simulation, as measured).']
    for inside, label in ((True, f'the range its W3 covers, I / I_hat in '
                                 f'[{low:.3g}, {high:.3g}]'),
                          (False, 'every simulated I / I_hat')):
        mix, pid, lead = (worst(name, inside) for name in ('mixsyn', 'PID', 'H-infinity'))
        beats = not mix['diverged'] and all(
            other['diverged'] or mix['rms_error_rad'] < other['rms_error_rad']
            for other in (pid, lead))
        text.append(f'Worst case over {label}: mixsyn {cell(mix)}, PID {cell(pid)}, lead '
                    f'{cell(lead)}: mixsyn {"beats both" if beats else "does not beat both"}.')
    nominal = {name: _at(simulation_rows, name, 1.0) for name in ('mixsyn', 'PID', 'H-infinity')}
    text.append('Nominal (I = I_hat): RMS mixsyn {:.2f}, PID {:.2f}, lead {:.2f} mrad; peak '
                'actuator force mixsyn {:.0f}, PID {:.0f}, lead {:.0f} N.'.format(
                    *(1e3 * nominal[n]['rms_error_rad'] for n in nominal),
                    *(nominal[n]['peak_force_n'] for n in nominal)))
    return '  '.join(text)


def _simulation_tables(simulation_rows, experiment_rows, sweep_rows):
    """Return the Markdown lines of the simulated sweep, the paper's experiments, findings."""
    names = list(CONTROLLER_TYPES)
    ratios = sorted({r['ratio'] for r in simulation_rows})
    lines = [
        '',
        '### Nonlinear simulation',
        '',
        "closed_loop.simulate (the nodes' chain in process: fusion, controller, allocator, "
        'valve-chamber force loops, friction, end stops, sensor noise, seed 1; one sample of '
        f'delay at 500 Hz), sine of 0.2 rad at 0.5 Hz about 0.785 rad for '
        f'{simulation_rows[0]["duration_s"]:g} s from rest on the reference, with '
        'acceleration feedforward I_hat gamma_ddot_des.  RMS of '
        'gamma_des - gamma (true) over the whole run, in mrad; a run stops and is marked '
        'diverged when the joint leaves its end stops or the error exceeds 1 rad.',
        '',
        '| controller | ' + ' | '.join(f'RMS at I / I_hat = {r:g}' for r in ratios) + ' |',
        '|---|' + '---|' * len(ratios),
    ]
    for name in names:
        rows = {r['ratio']: r for r in simulation_rows if r['controller'] == name}
        lines.append('| ' + ' | '.join([name] + [_rms_cell(rows[r]) for r in ratios]) + ' |')
    lines += [
        '',
        '| controller | I / I_hat | RMS (mrad) | RMS from 1 s (mrad) | max error (mrad) '
        '| peak force (N) | torque limited (s) | result |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for index, row in enumerate(simulation_rows + experiment_rows):
        label = f'{row["ratio"]:.3g}'
        if index >= len(simulation_rows):
            label += f' (I = {row["inertia"]:g}, I_hat = {row["inertia_estimate"]:g})'
        lines.append('| ' + ' | '.join([
            row['controller'], label, f'{1e3 * row["rms_error_rad"]:.2f}',
            f'{1e3 * row["settled_rms_error_rad"]:.2f}', f'{1e3 * row["max_error_rad"]:.2f}',
            f'{row["peak_force_n"]:.1f}', f'{row["torque_saturation_time_s"]:.3f}',
            row['divergence_reason'] or 'ran to the end']) + ' |')
    lines += ['', _simulation_findings(simulation_rows, experiment_rows, sweep_rows)]
    return lines


def _simulation_findings(simulation_rows, experiment_rows, sweep_rows):
    """Return the paragraph on what the simulation shows, written from its numbers."""
    def row(name, ratio):
        return _at(simulation_rows, name, ratio)

    def pick(name, rows):
        return next(r for r in rows if r['controller'] == name)

    high = max(r['ratio'] for r in simulation_rows)
    low = min(r['ratio'] for r in simulation_rows)
    pid_high, hinf_high = row('PID', high), row('H-infinity', high)
    text = ['Findings (simulation).  Every design feeds forward I_hat gamma_ddot_des, so away '
            'from I = I_hat the torque (I - I_hat) gamma_ddot_des is left to the feedback and '
            'the RMS grows on both sides for every design.']
    if pid_high['diverged']:
        text.append(f'At I / I_hat = {high:g} the PID run diverged '
                    f'({pid_high["divergence_reason"]}).')
    else:
        linear_unstable = not _at(sweep_rows, 'PID', high)['stable']
        text.append(f'At I / I_hat = {high:g} the PID run was not flagged divergent within '
                    f'its {pid_high["duration_s"]:g} s (error below the bound, joint within the '
                    'end stops)'
                    + (', although its linear loop with the lag is unstable there: friction '
                       'and the torque and force limits are not in the linear model.'
                       if linear_unstable else '.'))
    better_high = hinf_high['rms_error_rad'] < pid_high['rms_error_rad']
    pd_high = row('PD', high)
    text.append(f'The lead tracks {"better" if better_high else "worse"} than the PID there '
                f'({1e3 * hinf_high["rms_error_rad"]:.0f} against '
                f'{1e3 * pid_high["rms_error_rad"]:.0f} mrad); the PD baseline has '
                f'{1e3 * pd_high["rms_error_rad"]:.0f} mrad.')
    pid_low, hinf_low = row('PID', low), row('H-infinity', low)
    lead_better_low = hinf_low['rms_error_rad'] < pid_low['rms_error_rad']
    text.append(f'At I / I_hat = {low:g} the lead has {1e3 * hinf_low["rms_error_rad"]:.1f} mrad '
                f'and the PID {1e3 * pid_low["rms_error_rad"]:.1f} mrad'
                + (": the lead's low linear phase margin there does not show as worse "
                   'tracking.' if lead_better_low else '.'))
    if experiment_rows:
        over = [r for r in experiment_rows if r['inertia'] < r['inertia_estimate']]
        under = [r for r in experiment_rows if r['inertia'] > r['inertia_estimate']]
        if over:
            pid_o, hinf_o = pick('PID', over), pick('H-infinity', over)
            agrees = hinf_o['rms_error_rad'] < pid_o['rms_error_rad']
            text.append(f'The paper\'s overestimated case (I = {pid_o["inertia"]:g}, I_hat = '
                        f'{pid_o["inertia_estimate"]:g}): lead {1e3 * hinf_o["rms_error_rad"]:.2f}'
                        f', PID {1e3 * pid_o["rms_error_rad"]:.2f} mrad, '
                        + ('as the paper reports (the lead tracks better).' if agrees else
                           'unlike the paper, which reports better tracking for the lead.'))
        if under:
            pid_u = pick('PID', under)
            nominal = row('PID', 1.0)
            factor = pid_u['rms_error_rad'] / nominal['rms_error_rad']
            text.append(f'Its underestimated case (I = {pid_u["inertia"]:g}, I_hat = '
                        f'{pid_u["inertia_estimate"]:g}): the PID has '
                        f'{1e3 * pid_u["rms_error_rad"]:.1f} mrad, {factor:.1f} times its '
                        'nominal RMS, '
                        + ('the significant deterioration the paper reports.' if factor > 2.0
                           else 'less deterioration than the paper reports.'))
    return '  '.join(text)
