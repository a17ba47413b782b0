"""Mutated calibration files (values to extremes, keys dropped or given twice, types swapped,
backend, rig and dates changed, alias bombs, deep nesting, huge integers, cut or flipped text):
``labrig calibrate --show --file F`` and a short virtual ``labrig slew --calibration F`` each exit 0
with a valid result or one line and exit 2, never 1, a traceback or a hang, and a file that should
not be used never arms the rig (tests/fuzz_calibration.py: the harness and its oracle).

A small deterministic budget here; ``python -P benchmarks/fuzz.py`` runs a large one."""

from __future__ import annotations

from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings

import fuzz_calibration as fz

SUITE = settings(max_examples=40, derandomize=True, database=None, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
STATS: Counter = Counter()


@pytest.fixture(scope="module")
def base():
    return fz.make_base()


@pytest.fixture(scope="module")
def truth():
    return fz.truth()


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("cal-fuzz")


@SUITE
@given(muts=fz.mutations())
def test_a_mutated_calibration_file_is_used_sane_or_refused_in_one_line(muts, base, truth, work):
    fz.check(muts, base, truth, work, STATS)


def test_the_harness_sees_both_outcomes(base, truth, work):
    # The unmutated file arms; one the oracle refuses (another rig) is refused by both commands:
    # the harness can tell the outcomes apart (it is not refusing, or accepting, everything).
    assert fz.check([("scale", ("result", "c_p"), 1.1)], base, truth, work) == "shown+armed"
    assert fz.check([("rig", "solar-panel")], base, truth, work) == "refused+refused"
    assert fz.check([("backend", "serial")], base, truth, work) == "shown+refused"
    assert fz.check([("duplicate", 3, True)], base, truth, work) == "refused+refused"
