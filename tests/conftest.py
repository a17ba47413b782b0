"""Fixtures for every test folder.

No test reads or writes the user's own data: ``LABRIG_DATA_DIR`` (where ``labrig calibrate`` writes
by default and ``labrig slew`` looks for calibrations, besides the rig file's directory) points at a
fresh temporary directory in each test, and child processes inherit it.
"""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def labrig_data_dir(tmp_path_factory, monkeypatch):
    """The per-user data directory of this test: empty, private, and the one every command uses."""
    d = tmp_path_factory.mktemp("labrig-data")
    monkeypatch.setenv("LABRIG_DATA_DIR", str(d))
    return d
