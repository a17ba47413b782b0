"""Fixtures of the driver tests: the in-memory fake backend (tests/fake_daq.py)."""

from __future__ import annotations

import pytest

from fake_daq import FakeDAQ


@pytest.fixture
def fake() -> FakeDAQ:
    return FakeDAQ()


@pytest.fixture
def fake_cls() -> type[FakeDAQ]:
    return FakeDAQ
