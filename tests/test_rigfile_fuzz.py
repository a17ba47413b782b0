"""Mutated rig files (values replaced by extremes or scaled, keys dropped or given twice, types
swapped, sections nested, YAML 1.1 forms, tags, alias bombs, deep nesting, huge integers):
``labrig design`` and a short virtual ``labrig slew`` each exit 0 with a valid result (the slew may
stop on an interlock, exit 3) or print one line and exit 2 — never exit 1, a traceback, a warning
or a hang — and what no rig file can hold is refused (tests/fuzz_rigfiles.py: harness and oracle).

A small deterministic budget here; ``python -P benchmarks/fuzz.py --harness rigfiles`` runs a
large one."""

from __future__ import annotations

from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fuzz_rigfiles as fz

SUITE = settings(max_examples=60, derandomize=True, database=None, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
STATS: Counter = Counter()


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("rig-fuzz")


@SUITE
@given(rig=st.sampled_from(fz.RIGS), muts=fz.mutations())
def test_a_mutated_rig_file_gives_a_result_or_one_line(rig, muts, work):
    fz.check(rig, muts, work, STATS)


def test_the_harness_reaches_both_outcomes_and_its_oracle_bites(work):
    """The suite's examples are not all refused at load (the slew runs too), and the oracle's
    must-refuse cases are met: a harness that only ever saw one outcome would prove nothing."""
    if not STATS:
        pytest.skip("run with the fuzz test above")
    assert STATS["design 2"] > 0 and STATS["design 0, slew 0"] > 0, STATS
    assert STATS["refused as it must"] > 0, STATS


@pytest.mark.parametrize("muts, refused", [
    ([("dup", ("beam", "EI"), False)], "dup"),
    ([("bomb", ("controller", "H"), 9)], "bomb"),
    ([("deep", ("beam", "gauges"), 20_000)], "deep"),
    ([("bigint", ("model", "n_modes"), 4300)], "bigint"),
    ([("raw", ("controller", "slew_time"), "1:30")], "controller.slew_time not a finite number"),
    ([("set", ("name",), "")], "name"),
    # refused by labrig's bound, not the oracle's
    ([("set", ("sim", "truth_modes"), 100_000)], None),
    ([("raw", ("beam", "h"), "1e-3")], None),                  # a float in YAML 1.2: may be valid
])
def test_the_oracle_says_what_must_be_refused(muts, refused):
    _, judged, flags = fz.apply(muts, fz.base("steel-beam"))
    assert fz.must_refuse(judged, flags) == refused


def test_a_shipped_rig_unmutated_passes_through_the_harness(work):
    stats: Counter = Counter()
    for rig in fz.RIGS:
        assert fz.check(rig, [("scale", ("beam", "EI"), 1.0)], work, stats) == "design 0, slew 0"
