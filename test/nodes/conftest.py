"""Fixtures for nodes built in-process and driven by direct calls (never spun)."""

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from ros_helpers import next_domain_id


@pytest.fixture(scope='module')
def context():
    """Return a private rclpy Context on a domain of its own, shut down after the module."""
    context = Context()
    rclpy.init(context=context, domain_id=next_domain_id())
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def make_node(context):
    """Return make(node_class, **parameters) -> a node on the context, destroyed afterwards."""
    made = []

    def make(node_class, **overrides):
        params = [Parameter(name, value=value) for name, value in overrides.items()]
        node = node_class(context=context, parameter_overrides=params)
        made.append(node)
        return node
    yield make
    for node in made:
        node.destroy_node()
