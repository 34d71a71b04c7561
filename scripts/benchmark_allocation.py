#!/usr/bin/env python3
"""
Time allocate() for each mode against a bare two-multiplication function call.

Plain script (no pytest): python3 scripts/benchmark_allocation.py [--calls N] [--repeat R].
Prints microseconds per call (best of R runs of N calls) and the ratio to the baseline, for a
torque well inside the limits and one beyond them (the saturation path).
"""

import argparse
import math
from pathlib import Path
import sys
import timeit

try:
    from dualjoint_ros.core.allocation import allocate, MODES
    from dualjoint_ros.core.geometry import Geometry
except ImportError:  # run from a source checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from dualjoint_ros.core.allocation import allocate, MODES
    from dualjoint_ros.core.geometry import Geometry


def baseline(a, b, c):
    """Return a * b * c: the cost of a bare Python call with two multiplications."""
    return a * b * c


def per_call_us(statement, namespace, calls, repeat):
    """Return the best time per call (us) of the statement string over repeat runs."""
    timer = timeit.Timer(statement, globals=namespace)
    return min(timer.repeat(number=calls, repeat=repeat)) / calls * 1e6


def main(argv=None):
    """Parse arguments, run the timings, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--calls', type=int, default=200_000, help='calls per run')
    parser.add_argument('--repeat', type=int, default=5, help='runs; the best is reported')
    parser.add_argument('--gamma-deg', type=float, default=30.0, help='joint angle (deg)')
    parser.add_argument('--force-limit', type=float, default=510.0, help='F_max (N)')
    args = parser.parse_args(argv)
    if args.calls < 1 or args.repeat < 1:
        parser.error('--calls and --repeat must be >= 1')

    gamma = math.radians(args.gamma_deg)
    j_1, j_2 = Geometry().jacobian(gamma)
    peak = args.force_limit * (abs(j_1) + abs(j_2))
    namespace = {'allocate': allocate, 'baseline': baseline, 'j_1': j_1, 'j_2': j_2,
                 'gamma': gamma, 'limit': args.force_limit}
    base = per_call_us('baseline(j_1, j_2, gamma)', namespace, args.calls, args.repeat)
    print(f'{args.calls} calls, best of {args.repeat}; gamma = {args.gamma_deg:g} deg, '
          f'attainable torque {peak:.2f} N m; Python {sys.version.split()[0]}')
    print(f'{"case":<28} {"us/call":>8} {"ratio":>7}')
    print(f'{"baseline a * b * c":<28} {base:8.3f} {1.0:7.1f}')
    for mode in MODES:
        for label, tau in (('inside', 0.5 * peak), ('saturated', 1.2 * peak)):
            namespace.update(tau=tau, mode=mode)
            cost = per_call_us('allocate(j_1, j_2, gamma, tau, mode, limit, 0.5, 100.0)',
                               namespace, args.calls, args.repeat)
            print(f'{mode + " (" + label + ")":<28} {cost:8.3f} {cost / base:7.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
