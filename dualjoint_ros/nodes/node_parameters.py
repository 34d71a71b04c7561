"""
Node parameters: declared from the core's Param table, validated by building, applied after.

The on-set callback only decides (validate, then apply): it checks every value, then builds
the node's core objects from the candidate set (``build``), refusing with the core's reason;
the post-set callback takes the change live with the objects that build returned, so a
parameter set is built once.  A ConfigurationError of the core is the one refusal caught.
"""

import math

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.parameters import check_value, Param

__all__ = ['GEOMETRY_PARAMS', 'INPUT_TIMEOUT', 'NodeParameters', 'descriptor', 'geometry_from']

GEOMETRY_PARAMS = (
    Param('geometry.psi', math.pi / 2.0, 'Separating angle psi of the two actuators [estimate]',
          'rad', low=0.01, high=math.pi - 0.01, read_only=True),
    Param('geometry.r', 0.05, 'Crank arm length r [estimate]', 'm', low=1e-3, high=10.0,
          read_only=True),
    Param('geometry.k', 0.20, 'Shortest actuator length k [estimate]', 'm', low=1e-3,
          high=10.0, read_only=True),
)
INPUT_TIMEOUT = Param(
    'input_timeout', 0.05, 'Age of the last good input after which the node goes to its safe '
    'output', 's', low=0.001, high=10.0)

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def geometry_from(params):
    """Return the Geometry held in a parameter dict (GeometryError if it is invalid)."""
    return Geometry(params['geometry.psi'], params['geometry.r'], params['geometry.k'])


def descriptor(param):
    """Return the ROS ParameterDescriptor of a Param (type, range, read-only, description)."""
    unit = f' [{param.unit}]' if param.unit else ''
    result = ParameterDescriptor(
        name=param.name, type=_TYPES[param.kind], description=param.description + unit,
        read_only=param.read_only,
        additional_constraints=f'allowed: {param.allowed()}')
    if param.kind is float and param.low is not None and param.high is not None:
        result.floating_point_range = [
            FloatingPointRange(from_value=float(param.low), to_value=float(param.high))]
    elif param.kind is int and param.low is not None and param.high is not None:
        result.integer_range = [IntegerRange(from_value=int(param.low),
                                             to_value=int(param.high), step=1)]
    return result


class NodeParameters:
    """
    Mixin of DualJointNode: the PARAMS table declared, read, validated and applied.

    Uses the node's ``build(params)`` (the core objects, or a ConfigurationError) and
    ``apply_parameters(changed, built)`` hooks.
    """

    PARAMS = ()

    def _declare_parameters(self, extra=()):
        self._specs = {param.name: param for param in self.PARAMS}
        for param in self.PARAMS + tuple(extra):
            self.declare_parameter(param.name, param.default, descriptor(param))
        self._pending = None  # (candidate params, built) of the set being validated
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)

    def read_parameters(self, check=True):
        """Return the node's current parameter values, each checked (ParameterError)."""
        return {name: check_value(spec, self.get_parameter(name).value) if check
                else self.get_parameter(name).value for name, spec in self._specs.items()}

    def _on_set_parameters(self, parameters):
        """Refuse a change unless every value and the resulting configuration are valid."""
        candidate = dict(self.params)
        try:
            for parameter in parameters:
                spec = self._specs.get(parameter.name)
                if spec is not None:
                    candidate[parameter.name] = check_value(spec, parameter.value)
            sim_time = next((p.value for p in parameters if p.name == 'use_sim_time'), None)
            if sim_time is not None and sim_time != self.sim_time:
                self.check_sim_time(candidate, sim_time)
            self._pending = (candidate, self.build(candidate))
        except ConfigurationError as error:
            self._pending = None
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def check_sim_time(self, params, sim_time):
        """Raise ConfigurationError if this node cannot take use_sim_time = sim_time live."""

    def _post_set_parameters(self, parameters):
        changed = set()
        for parameter in parameters:
            if parameter.name == 'use_sim_time':
                self.sim_time = parameter.value
            spec = self._specs.get(parameter.name)
            if spec is not None:
                self.params[parameter.name] = check_value(spec, parameter.value)
                changed.add(parameter.name)
        pending, self._pending = self._pending, None
        if not changed:
            return
        self.get_logger().info(
            'parameters changed: ' + ', '.join(
                f'{name}={self.params[name]!r}' for name in sorted(changed)))
        if self.configured:
            built = pending[1] if pending and pending[0] == self.params else \
                self.build(self.params)
            self.apply_parameters(changed, built)
