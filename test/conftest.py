"""Shared fixtures: an isolated DDS domain per test, processes always cleaned up, a probe."""

import pytest
from ros_helpers import next_domain_id, Probe, Processes


@pytest.fixture
def domain_id():
    return next_domain_id()


@pytest.fixture
def processes(domain_id, tmp_path):
    group = Processes(domain_id, tmp_path)
    yield group
    group.stop_all()


@pytest.fixture
def probe(domain_id):
    probe = Probe(domain_id)
    yield probe
    probe.close()
