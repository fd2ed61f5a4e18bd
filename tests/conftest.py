"""What the DDS tests share: a ROS domain of each test's own, loopback only."""

from __future__ import annotations

import itertools
import os

import pytest

from quad_tools.fly import DOMAINS

#: Each test of this run takes the next domain, starting at an offset from the pid, so that two runs
#: on one machine seldom share one.
_next = itertools.count(os.getpid())


@pytest.fixture
def env(monkeypatch) -> dict[str, str]:
    """Set this test's domain and loopback discovery here, and return the environment for its
    child processes."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAINS[next(_next) % len(DOMAINS)]))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('PYTHONUNBUFFERED', '1')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    return dict(os.environ)
