"""The named states of a slew: interlocks, stop requests, the law's phases and the loop's
lifecycle serialise to the values recordings, JSON and the screen have always carried."""

import json
import pickle

import numpy as np
import pytest

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.control.phases import PHASE_CODES, Phase, PhaseCode
from labrig.errors import ExitCode
from labrig.loop import (
    HARD_STOPS,
    TRANSITIONS,
    Lifecycle,
    LoopState,
    SlewLoop,
    SlewOptions,
    StopRequest,
)
from labrig.rig import build_rig
from labrig.safety import STOPPING, Interlock, exit_code_for
from labrig.strenum import StrEnum

# The names as they were strings, before the enums.
INTERLOCKS = ("limit_switch", "soft_limit", "sensor_range", "sensor_rail", "open_bridge",
              "stale_sample", "dropped_samples", "disconnect", "link_protocol", "device_fault",
              "device_watchdog", "loop_watchdog", "recording_failed", "control_exception",
              "limit_cycle", "interrupted", "terminated")


@pytest.mark.parametrize("member", [Interlock.LIMIT_CYCLE, StopRequest.SOFT, Phase.TV,
                                    LoopState.ARMED])
def test_a_str_enum_member_is_its_value_wherever_it_is_written(member):
    value = member.value
    assert isinstance(member, str) and member == value and hash(member) == hash(value)
    assert str(member) == f"{member}" == "%s" % (member,) == format(member, "") == value  # noqa: UP031
    assert f"{member:>20}" == f"{value:>20}"
    assert json.dumps({member: [member]}) == json.dumps({value: [value]})
    assert {value: 1}[member] == 1 and type(member)(value) is member
    assert pickle.loads(pickle.dumps(member)) is member
    assert issubclass(type(member), StrEnum)


def test_the_interlocks_are_todays_names_and_their_exit_codes():
    assert tuple(STOPPING) == INTERLOCKS == tuple(m.value for m in Interlock)
    for name in INTERLOCKS:
        code = exit_code_for(name)
        expect = (130 if name in ("interrupted", "terminated") else
                  2 if name in ("link_protocol", "recording_failed") else 3)
        assert code == expect and isinstance(code, ExitCode)
    assert exit_code_for(None) == ExitCode.OK == 0


def test_the_stop_requests_and_the_phase_codes_keep_their_values():
    assert [m.value for m in StopRequest] == ["soft", "hard", "term", "hup", "quit", "fault",
                                              "loop_watchdog"]
    assert HARD_STOPS == ("hard", "term", "hup", "quit")
    assert {p.value: p for p in Phase} == {"const": Phase.CONST, "tv": Phase.TV,
                                           "ff": Phase.FF, "shaping": Phase.SHAPING}
    assert {m.name: m.value for m in PhaseCode} == {"SAFE": -1, "CONST": 0, "TV": 1, "FF": 2,
                                                    "SHAPING": 3, "STOP_RAMP": 4}
    # The recorded codes are plain ints, looked up by the law's phase or the schedule's string.
    assert PHASE_CODES == {"const": 0, "tv": 1, "ff": 2, "shaping": 3}
    assert all(type(v) is int for v in PHASE_CODES.values()) and PHASE_CODES["tv"] == 1


def test_the_lifecycle_allows_only_its_transitions():
    assert set(TRANSITIONS) == set(LoopState)
    assert all(LoopState.CLOSED in nxt for s, nxt in TRANSITIONS.items() if s != LoopState.CLOSED)
    lc = Lifecycle()
    for s in (LoopState.CONNECTED, LoopState.ARMED, LoopState.STOPPING, LoopState.SAFE,
              LoopState.CLOSED):
        lc.to(s)
    assert lc.history == ["idle", "connected", "armed", "stopping", "safe", "closed"]
    with pytest.raises(RuntimeError, match="cannot go from closed to armed"):
        lc.to(LoopState.ARMED)
    with pytest.raises(RuntimeError, match="cannot go from idle to armed"):
        Lifecycle().to(LoopState.ARMED)


def _loop(**kw):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=nominal_sensors(cfg.sim))
    kw.setdefault("target", cfg.controller.slew_angle)
    opts = SlewOptions(realtime=False, record_root=None, install_signals=False, **kw)
    return SlewLoop(rig, design(cfg), opts)


def test_a_run_goes_through_the_states_its_events_say():
    loop = _loop(duration=0.2)
    assert loop.lifecycle.state == LoopState.IDLE
    r = loop.run()
    assert r.exit_code == 0
    assert loop.lifecycle.history == ["idle", "connected", "armed", "safe", "closed"]


def test_a_controlled_stop_ramps_in_its_own_state():
    def ctrl_c(loop, tick):
        if tick == 50:
            loop._on_sigint(2, None)
    loop = _loop(duration=0.3, on_tick=ctrl_c)
    r = loop.run()
    assert r.exit_status == "interrupted" and r.exit_code == 130
    assert loop.lifecycle.history == ["idle", "connected", "armed", "stopping", "safe", "closed"]


def test_a_controlled_stops_ramp_takes_the_tick_it_was_seen_in_and_the_safe_row_its_newest_sample(
        tmp_path):
    """The ramp's rows follow the last armed row with no tick or instant left out, each its own
    new sample, down to 0 V; the safe stop's row stands beside the ramp's newest sample, not the
    one from before the ramp (the recording's angle and strains do not jump back at its end)."""
    from labrig.record import load

    def ctrl_c(loop, tick):
        if tick == 50:
            loop._on_sigint(2, None)
    loop = _loop(duration=0.3, on_tick=ctrl_c, stop_ramp_s=0.02, record_dir=tmp_path / "r")
    assert loop.run().exit_status == "interrupted"
    run = load(tmp_path / "r")
    ramp = run["phase"] == int(PhaseCode.STOP_RAMP)
    armed = run["phase"] >= 0
    assert ramp.sum() == 20 and run["phase"][-1] == int(PhaseCode.SAFE)
    ticks, t, seq = run["tick"][armed], run["t_s"][armed], run["seq"][armed]
    assert (np.diff(ticks) == 1).all() and np.allclose(np.diff(t), 1e-3)
    assert (np.diff(seq) == 1).all()                   # each tick, armed or ramping, a new sample
    assert run["command_v"][ramp][-1] == 0.0
    assert run["seq"][-1] == seq[-1] and run["t_s"][-1] == pytest.approx(t[-1] + 1e-3)
    for col in ("angle_rad", "strain_0", "ai_0"):
        assert run[col][-1] == run[col][armed][-1]


def test_a_stop_before_arming_goes_safe_without_arming_and_a_refusal_closes_from_idle():
    loop = _loop(duration=0.2)
    loop.stop_request = StopRequest.TERM
    assert loop.run().exit_status == "terminated"
    assert loop.lifecycle.history == ["idle", "connected", "safe", "closed"]
    refused = _loop(duration=0.2, target=10.0)
    with pytest.raises(Exception, match="outside the soft limits"):
        refused.run()
    assert refused.lifecycle.history == ["idle", "closed"]
