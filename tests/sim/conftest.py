"""Fixtures of the simulated-rig tests (the helpers are in sim_helpers.py)."""

from __future__ import annotations

import pytest

from labrig import config


@pytest.fixture(scope="session")
def steel():
    return config.load("steel-beam")


@pytest.fixture(scope="session")
def panel():
    return config.load("solar-panel")
