"""
Checks of numeric settings and inputs shared by the core modules: finite numbers and bounds.

Each check returns the value as a float or raises the exception class its caller passes
(``PlantError``, ``HydraulicsError``, ...), with a message that names the parameter, the
bound and its unit, and the value given.  A bool is not taken for a number.  ``unit`` is a
suffix written after the bound, with its leading space: ``' s'`` gives 'period must be > 0 s'.
Pure Python; the message is only built when the check fails (some checks run every sample).
"""

import math

__all__ = ['at_least', 'finite_number', 'integer_at_least', 'positive_number']


def finite_number(name, value, error, unit=''):
    """
    Return value as a float after checking it is a finite real number, else raise error.

    Messages: '<name> must be a number[ in<unit>], got ...', '<name> must be finite, got ...'.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f'{name} must be a number{" in" + unit if unit else ""}, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise error(f'{name} must be finite, got {value!r}')
    return value


def at_least(name, value, bound, error, unit='', strict=False):
    """
    Return value as a float after checking it is finite and >= bound (> bound if strict).

    Raises error with '<name> must be a number >= <bound><unit>' (not a number), '... must be
    finite and >= ...' (inf, nan) or '... must be >= <bound><unit>, got <value>'.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f'{name} must be a number {_bound(bound, unit, strict)}, got {value!r}')
    value = float(value)
    if not (math.isfinite(value) and (value > bound if strict else value >= bound)):
        finite = '' if math.isfinite(value) else 'finite and '
        raise error(f'{name} must be {finite}{_bound(bound, unit, strict)}, got {value!r}')
    return value


def positive_number(name, value, error, unit=''):
    """Return value as a float after checking it is a finite number > 0, else raise error."""
    return at_least(name, value, 0.0, error, unit, strict=True)


def integer_at_least(name, value, minimum, error):
    """Return value after checking it is an integer (not a bool) >= minimum, else raise error."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise error(f'{name} must be an integer >= {minimum}, got {value!r}')
    return value


def _bound(bound, unit, strict):
    """Return the bound as the messages write it: '> 0 s', '>= 0.001'."""
    return f'{">" if strict else ">="} {bound:g}{unit}'
