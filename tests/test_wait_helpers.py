"""tests/wait_helpers.py's ``end_by_signal``: what a test started is stopped, whatever happens."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest
from wait_helpers import alive, end_by_signal

_IGNORES_SIGINT = ("import signal, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                   "print('up', flush=True); time.sleep(60)")


def test_a_process_that_ends_on_the_signal_gives_its_output():
    # Python's own Ctrl-C handler set in the child: one started with SIGINT ignored (a shell's
    # background job) would inherit the ignoring
    code = ("import signal, time; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "print('up', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "up\n"
    out, err = end_by_signal(proc, signal.SIGINT, 10)
    assert proc.returncode != 0 and "KeyboardInterrupt" in err


def test_a_process_that_ignores_the_signal_is_killed_and_the_timeout_raised():
    proc = subprocess.Popen([sys.executable, "-c", _IGNORES_SIGINT], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "up\n"
    with pytest.raises(subprocess.TimeoutExpired):
        end_by_signal(proc, signal.SIGINT, 0.5)
    assert proc.returncode == -signal.SIGKILL and not alive(proc.pid)
