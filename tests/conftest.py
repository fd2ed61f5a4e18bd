"""What the DDS tests share: a ROS domain of each test's own, loopback only."""

from __future__ import annotations

import itertools
import os

import pytest

#: Domains 1 to 101, as ROS 2 advises: from 102 on, DDS ports fall in Linux's ephemeral range,
#: where a socket some other program was given can take the port a participant needs.
_DOMAINS = 101
#: Each test of this run takes the next one, starting at an offset from the pid, so that two runs
#: on one machine seldom share one.
_next = itertools.count(os.getpid())


@pytest.fixture
def ros_env(monkeypatch) -> dict[str, str]:
    """Set this test's domain and loopback discovery here, and return them for child processes."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(1 + next(_next) % _DOMAINS))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('PYTHONUNBUFFERED', '1')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    return dict(os.environ)
