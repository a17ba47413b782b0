"""labrig reproduce: a reduced run (Fig. 4's three cases) yields Tables 3–5 and the scoreboard from
its own recordings (checked against each run's meta.json and the paper's typed numbers, which
must agree with the rig files' paper: sections); zeroing the strain gains flips the
strain-feedback verdict; a case that raises is a failed run, not a failed command; results.json is
strict JSON and the same for the same seed on 1 or 2 processes; report.html references nothing
outside itself; Ctrl-C keeps the finished runs; bad input is one line, exit 2."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from labrig import cli, config
from labrig.commands import reproduce as reproduce_command
from labrig.record import load
from labrig.reproduce import cases as case_list
from labrig.reproduce import measure, paper, session
from labrig.reproduce.claims import HOLDS, NOT_HOLD, STRAIN_RESIDUAL_RATIO
from labrig.reproduce.readings import READINGS, SHIPPED

SEED = 3
FIG4 = ("fig4-angle", "fig4-root", "fig4-all")


def strict_json(text: str) -> dict:
    def refuse(token: str) -> None:
        raise AssertionError(f"not strict JSON: {token}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def fig4(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Fig. 4's three cases under the shipped reading, on 2 processes."""
    out = tmp_path_factory.mktemp("repro") / "out"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["reproduce", "--out", str(out), "--cases", "fig4", "--readings", SHIPPED,
                       "--seed", str(SEED), "--jobs", "2", "--json"])
    printed = strict_json(buf.getvalue())
    results = strict_json((out / "results.json").read_text(encoding="utf-8"))
    return {"rc": rc, "out": out, "printed": printed, "results": results}


def entry(results: dict, case: str, reading: str = SHIPPED) -> dict:
    (e,) = [e for e in results["runs"] if e["case"] == case and e["reading"] == reading]
    return e


def meta_of(out: Path, e: dict) -> dict:
    return load(out / e["run_dir"]).meta


def test_reduced_run_records_each_case(fig4: dict) -> None:
    out, res = fig4["out"], fig4["results"]
    assert fig4["rc"] == 0 and fig4["printed"]["failed"] == []
    assert sorted(e["case"] for e in res["runs"]) == sorted(FIG4)
    for e in res["runs"]:
        meta = meta_of(out, e)
        assert meta["exit_status"] == "ok" and meta["rig"]["name"] == "steel-beam"
        assert meta["gains"]["source"] == "paper" and meta["gains"]["feedback"] == e["feedback"]
        assert math.isclose(meta["slew"]["target_rad"], math.radians(45.0), rel_tol=1e-6)
        assert meta["slew"]["slew_time_s"] == 1.5 and meta["slew"]["duration_s"] == 10.0
        assert meta["rig"]["sim"]["seed"] == SEED
        # the report's figures are the run's own summary
        for key, value in e["figures"].items():
            assert value == pytest.approx(meta["summary"][key], rel=1e-12)
    fig = [f for f in res["figures"] if f["group"] == "fig4"]
    assert len(fig) == 1 and fig[0]["error"] is None
    assert (out / fig[0]["path"]).stat().st_size > 10_000
    assert fig[0]["cases"] == list(FIG4)


def test_tables_from_the_runs_and_the_paper(fig4: dict) -> None:
    out, res = fig4["out"], fig4["results"]
    t = res["by_reading"][SHIPPED]["tables"]
    steel = config.load("steel-beam")
    # Table 3: the paper's row is the paper's, and the rig file's copy agrees with it.
    (row,) = [r for r in t["table3"]["rows"] if r[0] == "steel-beam" and r[1].startswith("paper")]
    assert row[2:6] == list(paper.TABLE3["steel-beam"]) == list(steel.paper.gains)
    # Table 4: the paper's columns, and labrig's from each run's meta.json.
    cols = t["table4"]["columns"]
    era = cols.index("ERA on sim, paper gains Hz")
    model = cols.index("labrig model, paper gains Hz")
    for fb, case in (("angle", "fig4-angle"), ("angle & strains", "fig4-all")):
        rows = [r for r in t["table4"]["rows"] if r[0] == fb]
        key = "angle" if fb == "angle" else "all"
        assert [tuple(r[2:4]) for r in rows] == list(paper.TABLE4[key]["analysis"])
        assert [tuple(r[4:6]) for r in rows[:2]] == list(paper.TABLE4[key]["experiment"])
        meta = meta_of(out, entry(res, case))
        identified = meta["summary"]["modes"]["identified"]
        matched = {m["predicted_frequency_hz"]: m for m in identified
                   if m["predicted_frequency_hz"] is not None}
        assert matched, f"{case}: ERA matched no mode"
        shown = 0
        for r in rows:
            if r[era] is None:
                continue
            shown += 1
            m = matched[r[model]]            # on the row of the predicted mode it matched
            assert (r[era], r[era + 1]) == (m["frequency_hz"], m["damping_percent"])
            assert r[model + 1] == m["predicted_damping_percent"]
        assert shown == len(matched)
    # The decoupled steel model closed with angle feedback alone has no damping (Table 4's 0.0).
    angle_rows = [r for r in t["table4"]["rows"] if r[0] == "angle"]
    assert all(abs(r[model + 1]) < 1e-6 for r in angle_rows)
    # labrig's default-law columns are empty: those runs were not asked for, and say so
    assert all(r[cols.index("labrig model, default law Hz")] is None for r in t["table4"]["rows"])
    assert any("steel-design-all did not run" in n for n in t["table4"]["notes"])


def test_scoreboard_from_the_runs(fig4: dict) -> None:
    out, res = fig4["out"], fig4["results"]
    board = {c["id"]: c for c in res["by_reading"][SHIPPED]["claims"]}
    c = board["strain-residual"]
    resid = {n: meta_of(out, entry(res, n))["summary"]["residual_rms_root_strain"] for n in FIG4}
    assert [m["value"] for m in c["measured"]] == [resid[n] for n in FIG4]
    # the simulated rig shows the paper's result: strain feedback at most half the residual
    assert resid["fig4-root"] <= STRAIN_RESIDUAL_RATIO * resid["fig4-angle"]
    assert c["verdict"] == HOLDS
    peaks = {n: meta_of(out, entry(res, n))["summary"]["peak_root_strain"] for n in FIG4}
    p = board["peak-strain"]
    assert p["verdict"] == (HOLDS if 0 < 1 - peaks["fig4-all"] / peaks["fig4-root"] < 0.25
                            else NOT_HOLD)
    # claims whose runs were not asked for are not run, never guessed
    for cid in ("panel-overshoot", "critical-overshoot", "torque-shaping", "time-varying"):
        assert board[cid]["verdict"] == "not run" and board[cid]["measured"] == []
    assert fig4["printed"]["claims"][SHIPPED]["strain-residual"] == HOLDS


def test_zeroed_strain_gains_flip_the_strain_verdict(tmp_path: Path) -> None:
    """The same comparison with the root strain's gain zeroed (and a case whose rig does not
    validate, which must be a failed run, not a failed command)."""
    angle, root = (next(c for c in case_list.CASES if c.name == n) for n in FIG4[:2])
    g = list(config.load("steel-beam").paper.gains)
    root0 = case_list.with_overrides(root, **{"paper.gains": [g[0], 0.0, 0.0, 0.0]})
    broken = case_list.with_overrides(
        next(c for c in case_list.CASES if c.name == "fig4-all"), **{"beam.EI": -1.0})
    readings = [r for r in READINGS if r.name == SHIPPED]
    rc = reproduce_command.reproduce(tmp_path / "out", [angle, root0, broken], readings, SHIPPED,
                                     jobs=2, seed=SEED, as_json=True, argv=[])
    assert rc == 1                                   # a case failed; the others are reported
    res = strict_json((tmp_path / "out" / "results.json").read_text(encoding="utf-8"))
    bad = entry(res, "fig4-all")
    assert not bad["ok"] and "beam.EI" in bad["error"] and "\n" not in bad["error"]
    meta = meta_of(tmp_path / "out", entry(res, "fig4-root"))
    assert meta["gains"]["g"][:4] == [g[0], 0.0, 0.0, 0.0]       # the physics did change
    board = {c["id"]: c for c in res["by_reading"][SHIPPED]["claims"]}
    assert board["strain-residual"]["verdict"] == NOT_HOLD
    r = [m["value"] for m in board["strain-residual"]["measured"]]
    assert r[1] > STRAIN_RESIDUAL_RATIO * r[0]


def test_deterministic_for_a_seed_on_one_process(fig4: dict, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Two of the fixture's cases again, on one process: each run's entry of results.json (its
    figures, ERA's modes, the predictions, the command's shape) is the same."""
    two = ("fig4-angle", "fig4-all")
    rc = cli.main(["reproduce", "--out", str(tmp_path / "again"), "--cases", ",".join(two),
                   "--readings", SHIPPED, "--seed", str(SEED), "--jobs", "1", "--json"])
    assert rc == 0
    capsys.readouterr()
    again = strict_json((tmp_path / "again" / "results.json").read_text(encoding="utf-8"))
    assert again["timing"]["jobs"] == 1 and fig4["results"]["timing"]["jobs"] == 2
    for name in two:
        assert entry(again, name) == entry(fig4["results"], name)
    assert entry(again, "fig4-angle")["identified"]          # not equal for being empty


def test_report_html_is_self_contained(fig4: dict) -> None:
    out = fig4["out"]
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "http:" not in page and "https:" not in page and "href=" not in page
    srcs = re.findall(r'src="([^"]*)"', page)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "<script" not in page and "url(" not in page
    assert "Scoreboard" in page and "Table 4" in page and "Table 5" in page
    md = (out / "report.md").read_text(encoding="utf-8")
    for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md):
        assert (out / link).is_file()


def test_interrupt_keeps_the_finished_runs(tmp_path: Path) -> None:
    """Ctrl-C (a KeyboardInterrupt in the parent) after the first run: the runs not started are
    cancelled, those that finished are kept and recorded whole."""
    cases = [c for c in case_list.CASES if c.name in FIG4]
    readings = [r for r in READINGS if r.name == SHIPPED]
    out = session.check_out(tmp_path / "out")

    def interrupt(kind: str, done: int, total: int, text: str) -> None:
        if done:                                 # the first run or figure finished
            raise KeyboardInterrupt

    outcome = session.run(out, cases, readings, SHIPPED, jobs=1, seed=SEED, progress=interrupt)
    assert outcome.interrupted
    assert len(outcome.results) == 1            # one process: the first run, then Ctrl-C
    for res in outcome.results.values():
        assert res["ok"] and load(res["run_dir"]).meta["exit_status"] == "ok"
    started = {p.name for p in (out / "runs").iterdir()}
    assert started == {f"{SHIPPED}_{n}" for _, n in outcome.results}


@pytest.mark.parametrize("argv, words", [
    (["--cases", "fig9"], "--cases: no case or figure 'fig9'"),
    (["--readings", "kappa-1000"], "--readings: no reading 'kappa-1000'"),
    (["--jobs", "0"], "--jobs must be 1 to 64, got 0"),
    (["--jobs", "x"], "--jobs: invalid int value"),
])
def test_bad_input_is_one_line(argv: list[str], words: str, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(["reproduce", "--out", str(tmp_path / "o"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()             # refused before anything was made


def test_bad_out_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    (tmp_path / "theirs").mkdir()
    (tmp_path / "theirs" / "keep.txt").write_text("mine")
    for out, words in ((tmp_path / "file", "a file is in the way"),
                       (tmp_path / "theirs", "not empty and not written by labrig reproduce")):
        rc = cli.main(["reproduce", "--out", str(out), "--cases", "fig4-angle"])
        err = capsys.readouterr().err
        assert rc == 2 and words in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "theirs" / "keep.txt").read_text() == "mine"


def test_paper_numbers_agree_with_the_rig_files() -> None:
    def weights(key: str) -> tuple[list[float], float]:
        w = paper.TABLE2[key]
        return [q * w["Q_scale"] for q in w["Q"]], w["R"]

    crit = config.load("solar-panel").paper.critically_damped
    key = "solar-panel (critically damped)"
    assert list(crit.gains) == list(paper.TABLE3[key])
    q, r = weights(key)
    assert list(crit.weights.Q) == pytest.approx(q, rel=1e-12) and crit.weights.R == r
    for rig, table in (("steel-beam", paper.TABLE4), ("solar-panel", paper.TABLE5)):
        p = config.load(rig).paper
        assert list(p.gains) == list(paper.TABLE3[rig])
        q, r = weights(rig)
        assert list(p.weights.Q) == pytest.approx(q, rel=1e-12) and p.weights.R == r
        for fb in ("angle", "all"):
            for kind in ("analysis", "experiment"):
                rows = getattr(p, f"{kind}_{fb}")
                assert list(zip(rows.frequency_hz, rows.damping_percent)) == \
                    list(table[fb][kind])


def test_harmonic3_closed_forms() -> None:
    """A square wave's third harmonic is 1/3 of its fundamental, a sine's none, a triangle's 1/9
    (their Fourier series)."""
    t = np.arange(0, 10, 1e-3)
    f0 = 0.5
    phase = 2 * np.pi * f0 * t
    square = np.sign(np.sin(phase))
    tri = 2 / np.pi * np.arcsin(np.sin(phase))
    for u, want in ((square, 1 / 3), (np.sin(phase), 0.0), (tri, 1 / 9)):
        h = measure.harmonic3(t, 5.0 * u, 2.0)
        assert h is not None and h["fundamental_hz"] == pytest.approx(f0, rel=0.01)
        assert h["ratio"] == pytest.approx(want, abs=0.02)
    assert measure.harmonic3(t, 0.01 * square, 2.0) is None          # at rest


def test_plan_runs_the_figures_under_every_reading(tmp_path: Path) -> None:
    """The paper's cases under each reading asked for, labrig's own under the shipped one only
    (or the first asked for when it is not), each into a directory of its own."""
    by = {c.name: c for c in case_list.CASES}
    chosen = [by["fig4-angle"], by["steel-design-all"]]
    alt = next(r for r in READINGS if r.name != SHIPPED)
    shipped = next(r for r in READINGS if r.name == SHIPPED)
    jobs = session.plan(tmp_path, chosen, [shipped, alt], SHIPPED, SEED)
    assert [(j.reading, j.case.name) for j in jobs] == [
        (SHIPPED, "fig4-angle"), (SHIPPED, "steel-design-all"), (alt.name, "fig4-angle")]
    assert len({j.run_dir for j in jobs}) == 3
    jobs = session.plan(tmp_path, chosen, [alt], SHIPPED, SEED)
    assert [(j.reading, j.case.name) for j in jobs] == [
        (alt.name, "fig4-angle"), (alt.name, "steel-design-all")]


def test_a_reading_and_a_seed_reach_the_simulated_rig() -> None:
    from labrig.reproduce.runner import case_config

    case = next(c for c in case_list.CASES if c.name == "fig4-angle")
    for r in READINGS:
        cfg = case_config(case, tuple(dict(r.overrides).items()), 17)
        for key, value in r.overrides.items():
            section, name = key.split(".")
            assert getattr(getattr(cfg, section), name) == value
        assert cfg.sim["seed"] == 17                 # the sim: section stays data
        assert cfg.controller.slew_time == case.slew_time


def test_an_unreadable_recording_is_a_failed_run(fig4: dict, tmp_path: Path) -> None:
    import shutil

    from labrig.reproduce.runner import Job

    e = entry(fig4["results"], "fig4-angle")
    run_dir = tmp_path / "runs" / "x"
    shutil.copytree(fig4["out"] / e["run_dir"], run_dir)
    (run_dir / "meta.json").write_text("{", encoding="utf-8")
    case = next(c for c in case_list.CASES if c.name == "fig4-angle")
    job = Job(case=case, reading=SHIPPED, reading_overrides=(), seed=SEED, run_dir=str(run_dir))
    got = measure.record(job, {"ok": True, "exit_code": 0, "exit_status": "ok"}, tmp_path)
    assert not got["ok"] and "meta.json" in got["error"] and "figures" not in got


def _entry(case: str, **figures: float) -> dict:
    c = next(x for x in case_list.CASES if x.name == case)
    return {"case": case, "ok": True, "target_deg": c.target_deg, "slew_time_s": c.slew_time,
            "figures": figures, "identified": [], "command_harmonic3": None}


@pytest.mark.parametrize("ratio, verdict", [(0.49, HOLDS), (0.51, NOT_HOLD)])
def test_rules_at_their_thresholds(ratio: float, verdict: str) -> None:
    """Each rule's verdict turns where its stated threshold is: the residual ratios of the
    strain-feedback and torque-shaping claims, an overshoot of 2 % of the panel's 30°, identified
    damping twice the predicted."""
    from labrig.reproduce import claims

    def board(entries: list[dict]) -> dict[str, str]:
        return {c["id"]: c["verdict"] for c in claims.score(entries)}

    r = 100e-6
    b = board([_entry("fig4-angle", residual_rms_root_strain=r, overshoot_deg=0.1),
               _entry("fig4-root", residual_rms_root_strain=ratio * r),
               _entry("fig5-angle", residual_rms_root_strain=r,
                      overshoot_deg=30 * 0.04 * ratio),      # 2 % of 30° at ratio 0.5
               _entry("fig7-angle", residual_rms_root_strain=ratio * r)])
    assert b["strain-residual"] == b["torque-shaping"] == verdict
    assert b["panel-overshoot"] == (NOT_HOLD if verdict == HOLDS else HOLDS)
    e = _entry("fig5-all")
    e["identified"] = [{"frequency_hz": 0.33, "damping_percent": 4.0 / (2 * ratio),
                        "predicted_frequency_hz": 0.33, "predicted_damping_percent": 2.0},
                       {"frequency_hz": 0.2, "damping_percent": 0.1,     # unmatched: not mode 1
                        "predicted_frequency_hz": None, "predicted_damping_percent": None}]
    assert board([e])["identified-damping"] == verdict
