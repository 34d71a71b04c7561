"""
Declarative node parameters: name, type (from the default), unit, range, choices, live or not.

The nodes turn these into ROS parameter descriptors; the same table validates values and
writes the parameter tables of docs/nodes.md, so the three can never disagree.
"""

from dataclasses import dataclass
import math

from dualjoint_ros.core.errors import ConfigurationError

__all__ = ['Param', 'ParameterError', 'check_value']


class ParameterError(ConfigurationError):
    """A parameter value is refused: the text names the parameter and what is allowed."""


@dataclass(frozen=True)
class Param:
    """One parameter: its default fixes its type; low/high bound numbers, choices strings."""

    name: str
    default: object
    description: str
    unit: str = ''
    low: float = None
    high: float = None
    choices: tuple = ()
    read_only: bool = False

    @property
    def kind(self):
        """Return the Python type of the parameter (bool, int, float or str)."""
        return type(self.default)

    def allowed(self):
        """Return the allowed values as a person reads them."""
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        if self.low is not None or self.high is not None:
            low = '-inf' if self.low is None else f'{self.low:g}'
            high = 'inf' if self.high is None else f'{self.high:g}'
            return f'[{low}, {high}]'
        return {bool: 'true or false', str: 'any text'}.get(self.kind, 'any finite number')


def check_value(param, value):
    """Return value if param accepts it, else raise ParameterError naming param and the rule."""
    kind = param.kind
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if type(value) is not kind:
        raise ParameterError(
            f'{param.name} must be of type {kind.__name__}, got {type(value).__name__} '
            f'{value!r}')
    if kind in (int, float):
        if not math.isfinite(value):
            raise ParameterError(f'{param.name} must be finite, got {value!r}')
        if (param.low is not None and value < param.low) or (
                param.high is not None and value > param.high):
            raise ParameterError(
                f'{param.name} = {value!r} is out of range: allowed {param.allowed()}'
                + (f' {param.unit}' if param.unit else ''))
    if param.choices and value not in param.choices:
        raise ParameterError(f'{param.name} = {value!r} is not allowed: {param.allowed()}')
    return value
