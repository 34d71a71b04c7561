"""Fixtures for nodes built in-process and driven by direct calls (never spun)."""

import pytest
from rclpy.parameter import Parameter
from ros_helpers import next_domain_id, private_context


@pytest.fixture(scope='module')
def context():
    """Return a private rclpy Context on a domain of its own, shut down after the module."""
    with private_context(next_domain_id()) as context:
        yield context


@pytest.fixture
def make_node(context):
    """
    Return make(node_class, cli_args=None, **parameters) -> a node on the context.

    The parameters become overrides; every node made is destroyed afterwards.
    """
    made = []

    def make(node_class, cli_args=None, **overrides):
        params = [Parameter(name, value=value) for name, value in overrides.items()]
        node = node_class(context=context, cli_args=cli_args, parameter_overrides=params)
        made.append(node)
        return node
    yield make
    for node in made:
        node.destroy_node()
