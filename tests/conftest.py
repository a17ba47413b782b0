"""Fixtures for every test folder.

``tiny_tmpfs`` mounts a real, small filesystem for the tests of a full disk.

No test reads or writes the user's own data: ``LABRIG_DATA_DIR`` (where ``labrig calibrate`` writes
by default and ``labrig slew`` looks for calibrations, besides the rig file's directory) points at a
fresh temporary directory in each test, and child processes inherit it.
"""

from __future__ import annotations

import os
import subprocess
import uuid
from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def labrig_data_dir(tmp_path_factory, monkeypatch):
    """The per-user data directory of this test: empty, private, and the one every command uses."""
    d = tmp_path_factory.mktemp("labrig-data")
    monkeypatch.setenv("LABRIG_DATA_DIR", str(d))
    return d


@pytest.fixture
def no_python_can_config(monkeypatch, tmp_path):
    """python-can reads ~/.canrc, ~/can.conf, can.ini in the working directory and the CAN_*
    variables: none of this machine's (the CAN tests use it, ``pytestmark``)."""
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.chdir(tmp_path)


@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A tmpfs of ``size`` bytes mounted by the test, unmounted after it (root only)."""
    mounted = []

    def mount(size: int) -> Path:
        where = tmp_path / f"tmpfs-{uuid.uuid4().hex[:8]}"
        where.mkdir()
        if os.geteuid() != 0:
            pytest.skip("mounting a tmpfs needs root")
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            pytest.skip(f"mounting a tmpfs is not permitted here: {done.stderr.strip()[:200]}")
        mounted.append(where)
        return where

    try:
        yield mount
    finally:
        for where in mounted:
            subprocess.run(["umount", "-l", str(where)], capture_output=True)
