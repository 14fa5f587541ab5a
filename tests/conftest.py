"""The test suite's deadlines: every test has pytest-timeout's ``timeout`` (pyproject.toml); a
test marked ``slow`` (a real-time flight, a campaign end to end) gets ``SLOW_TIMEOUT_S`` instead,
unless it names its own with ``@pytest.mark.timeout``."""

from __future__ import annotations

import os

import pytest

# Every weedscout command a test starts ends with the test run, even a killed one
# (companion.orphans); mosquitto and MAVProxy get the same through signal_on_parent_death.
os.environ["WEEDSCOUT_EXIT_WITH_PARENT"] = "1"

SLOW_TIMEOUT_S = 300


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("slow") and not item.get_closest_marker("timeout"):
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT_S))
