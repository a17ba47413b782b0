"""labrig plot: the figure's data against the recordings it draws (the drawn lines carry the
recorded columns, converted rad → deg and strain → µε; --units volts the converter's volts, checked
against the rig's chain constants), the panels, t_f and the interlock at the run's own times,
--from/--to, --overlay, SVG/PDF by extension, no display needed; missing, torn and unreadable
recordings one line, exit 2."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from labrig import cli, config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.errors import BadInput
from labrig.loop import SlewLoop, SlewOptions
from labrig.record import Recorder, load
from labrig.report import plot
from labrig.rig import build_rig

REPO = Path(__file__).resolve().parents[1]
T_F = 0.5                   # the slews' --time: t_f of the recordings, s
DURATION = 1.5              # their --duration, s
RATE_HZ = 1000.0            # the shipped rigs' loop rate
CTRL_C_TICK, RAMP_S = 300, 0.2   # the soft stop's tick and its ramp to 0 V


def only_dir(root: Path) -> Path:
    (d,) = [p for p in root.iterdir() if p.is_dir()]
    return d


def slew_into(out: Path, rc: int, *argv: str) -> Path:
    assert cli.main(["slew", "--virtual", *argv, "--record", str(out)]) == rc
    return only_dir(out)


def tripping_rig(tmp_path: Path) -> Path:
    """The shipped panel with its high limit switch tripping 0.7 s into the armed phase (sim time
    1.2 s: bias removal and preflight take the first 0.5 s), as tests/test_runs.py makes it."""
    text = (config.RIGS_DIR / "solar-panel.yaml").read_text(encoding="utf-8")
    assert text.count("\nsim:") == 1 and "faults:" not in text
    text = text.replace("\nsim:", "\nsim:\n  faults: [{kind: limit_trip, switch: high, at: 1.2}]"
                        "\n  #", 1)
    path = tmp_path / "panel-trip.yaml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Short virtual slews of the steel beam (45°, t_f 0.5 s, 1.5 s recorded): with all strains
    fed back and with the angle alone; and the panel stopped by its limit switch at 0.7 s."""
    base = tmp_path_factory.mktemp("plot")
    short = ("--rig", "steel-beam", "--time", str(T_F), "--duration", str(DURATION))
    return {
        "all": slew_into(base / "all", 0, *short, "--feedback", "all"),
        "angle": slew_into(base / "angle", 0, *short, "--feedback", "angle"),
        "tripped": slew_into(base / "trip", 3, "--rig", str(tripping_rig(base)),
                             "--duration", "1"),
        "ctrl_c": soft_stopped(base / "ctrl-c"),
    }


def soft_stopped(run_dir: Path) -> Path:
    """The steel beam's slew recorded with a Ctrl-C at tick 300 (as tests/test_loop_states.py
    sends one): the interrupted interlock, then the command's ramp to 0 V, then the safe stop."""
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=nominal_sensors(cfg.sim))

    def ctrl_c(loop, tick):
        if tick == CTRL_C_TICK:
            loop._on_sigint(2, None)

    opts = SlewOptions(realtime=False, record_dir=run_dir, install_signals=False, duration=1.0,
                       target=cfg.controller.slew_angle, on_tick=ctrl_c, stop_ramp_s=RAMP_S)
    assert SlewLoop(rig, design(cfg), opts).run().exit_status == "interrupted"
    return run_dir


def axes_by_gid(fig) -> dict[str, object]:
    return {ax.get_gid(): ax for ax in fig.axes if ax.get_gid()}


def line(fig, gid: str):
    found = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == gid]
    assert found, f"no line {gid}"
    return found


def one_line(fig, gid: str):
    (ln,) = line(fig, gid)
    return ln


def lines_with(fig, gid: str) -> list:
    return [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == gid]


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = cli.main(["plot", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def bad(capsys, *argv: str) -> str:
    """The command's stderr for bad input: exit 2, one line, no traceback, nothing on stdout."""
    rc, out, err = run_cli(capsys, *argv)
    assert rc == 2, (rc, out, err)
    assert out == "" and len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


# --- the figure's data ----------------------------------------------------------------------

def test_si_lines_are_the_recorded_columns_in_degrees_and_microstrain(runs):
    run = load(runs["all"])
    fig = plot.figure([runs["all"]])
    axes = axes_by_gid(fig)
    assert set(axes) == {"col0:angle", "col0:strain_0", "col0:command"}
    # Top to bottom: angle, root strain, command (the paper's rows).
    order = sorted(axes, key=lambda g: -axes[g].get_position().y0)
    assert order == ["col0:angle", "col0:strain_0", "col0:command"]
    t = run["t_s"]
    for gid, want in (("run0:angle", run["angle_rad"] * 180.0 / math.pi),
                      ("run0:target", run["target_rad"] * 180.0 / math.pi),
                      ("run0:strain_0", run["strain_0"] * 1e6),
                      ("run0:command", run["command_v"])):
        ln = one_line(fig, gid)
        np.testing.assert_array_equal(ln.get_xdata(), t)
        np.testing.assert_allclose(ln.get_ydata(), want, rtol=1e-12, atol=0)
    # The units, against the slew asked for: the target the steel rig's 45°; the hub's end where
    # the run's summary (in degrees) says it ended; the root strain's peak in µε the summary's.
    angle = one_line(fig, "run0:angle").get_ydata()
    assert one_line(fig, "run0:target").get_ydata()[0] == pytest.approx(45.0, abs=1e-4)
    assert angle[-1] == pytest.approx(run.meta["summary"]["final_angle_deg"], abs=0.2)
    peak = np.max(np.abs(one_line(fig, "run0:strain_0").get_ydata()))
    assert peak == pytest.approx(run.meta["summary"]["peak_root_strain"] * 1e6, rel=1e-9)
    assert axes["col0:angle"].get_ylabel() == "hub angle (deg)"
    assert axes["col0:strain_0"].get_ylabel() == "root strain (µε)"
    assert axes["col0:command"].get_ylabel() == "motor command e_a (V)"
    # t_f at the slew's --time, in every row.
    t_f = lines_with(fig, "run0:t_f")
    assert len(t_f) == 3 and all(list(ln.get_xdata()) == [T_F, T_F] for ln in t_f)
    title = axes["col0:angle"].get_title()
    assert "angle + all strains feedback" in title and "steel-beam" in title
    assert run.meta["start_time"][:10] in title


def test_chosen_gauges_draw_their_columns(runs):
    run = load(runs["all"])
    assert plot.gauge_indices("root,0.22,0.5l", run) == [0, 1, 2]
    assert plot.gauge_indices("0.5, root", run) == [2, 0]
    assert plot.gauge_indices("2", run) == [2]
    assert plot.gauge_indices("strain_1,1", run) == [1]
    assert plot.gauge_indices("all", run) == [0, 1, 2]
    for spec in ("0.3", "3", "", "root,,0.5", "tip"):
        with pytest.raises(BadInput, match="--gauges"):
            plot.gauge_indices(spec, run)
    fig = plot.figure([runs["all"]], gauges=[2, 1])
    axes = axes_by_gid(fig)
    order = sorted(axes, key=lambda g: -axes[g].get_position().y0)
    assert order == ["col0:angle", "col0:strain_2", "col0:strain_1", "col0:command"]
    assert axes["col0:strain_1"].get_ylabel() == "0.22ℓ strain (µε)"
    for k in (1, 2):
        np.testing.assert_allclose(one_line(fig, f"run0:strain_{k}").get_ydata(),
                                   run[f"strain_{k}"] * 1e6, rtol=1e-12, atol=0)


def test_volts_are_the_converter_channels_of_the_chain(runs):
    run = load(runs["all"])
    wiring = run.meta["rig"]["wiring"]
    chain = run.meta["rig"]["signal_chain"]
    fig = plot.figure([runs["all"]], units="volts", gauges=[0, 1, 2])
    pot = one_line(fig, "run0:angle").get_ydata()
    np.testing.assert_array_equal(pot, run[f"ai_{wiring['pot_channel']}"])
    for k, ch in enumerate(wiring["strain_channels"]):
        np.testing.assert_array_equal(one_line(fig, f"run0:strain_{k}").get_ydata(),
                                      run[f"ai_{ch}"])
    cmd = one_line(fig, "run0:command").get_ydata()
    np.testing.assert_array_equal(cmd, run["dac_v"])
    # The command before the motor amplifier: e_a over its gain (2.7 on the paper's rig).
    np.testing.assert_allclose(cmd * chain["motor_gain"], run["command_v"], rtol=0, atol=1e-9)
    # They are the chain's volts: the pot's slope is c_p (MU/rad, Table 1) × 10 V/MU; each
    # bridge's is c_s × the strain amplifier's gain (Eq. 24, the run's nominal calibration).
    angle = run["angle_rad"]
    slope = np.polyfit(angle, pot, 1)[0]
    assert slope == pytest.approx(run.meta["calibration"]["c_p"] * chain["machine_unit"],
                                  rel=1e-6)
    for k, ch in enumerate(wiring["strain_channels"]):
        s = np.polyfit(run[f"strain_{k}"], run[f"ai_{ch}"], 1)[0]
        assert s == pytest.approx(run.meta["calibration"]["c_s"][k] * chain["strain_gain"],
                                  rel=1e-6)
    # The target through the same map: its volts are the pot's where the hub would be on target.
    target_v = one_line(fig, "run0:target").get_ydata()
    np.testing.assert_allclose(target_v - pot, slope * (run["target_rad"] - angle), atol=1e-9)
    axes = axes_by_gid(fig)
    assert axes["col0:angle"].get_ylabel() == "hub angle: pot, ai_0 (V)"
    assert axes["col0:command"].get_ylabel() == "command at the DAC (V)"


def test_window_crops_every_line_and_hides_markers_outside(runs):
    run = load(runs["all"])
    t = run["t_s"]
    fig = plot.figure([runs["all"]], t_from=0.2, t_to=1.0)
    keep = (t >= 0.2) & (t <= 1.0)
    assert keep.sum() == round(0.8 * RATE_HZ) + 1
    for gid, col in (("run0:angle", np.degrees(run["angle_rad"])), ("run0:command",
                                                                    run["command_v"])):
        ln = one_line(fig, gid)
        np.testing.assert_array_equal(ln.get_xdata(), t[keep])
        np.testing.assert_allclose(ln.get_ydata(), col[keep], rtol=1e-12, atol=0)
    assert axes_by_gid(fig)["col0:angle"].get_xlim() == (0.2, 1.0)
    assert len(lines_with(fig, "run0:t_f")) == 3
    late = plot.figure([runs["all"]], t_from=0.6)
    assert lines_with(late, "run0:t_f") == []
    assert one_line(late, "run0:angle").get_xdata()[0] == pytest.approx(0.6, abs=1e-9)


@pytest.mark.parametrize("argv, words", [
    (("--from", "-1"), "--from"),
    (("--to", "nan"), "--to"),
    (("--from", "1", "--to", "0.5"), "before --to"),
    (("--from", "0.5", "--to", "0.5"), "before --to"),
    (("--from", "1.6"), "beyond the run"),
    (("--to", "9"), "beyond the run"),
])
def test_bad_window_is_one_line(runs, capsys, argv, words):
    err = bad(capsys, str(runs["all"]), *argv)
    assert words in err


def test_interlock_and_stop_marked_at_the_events_time(runs):
    run = load(runs["tripped"])
    (ev,) = [e for e in run.events if e["name"] == "interlock"]
    assert ev["t_s"] == pytest.approx(0.7, abs=0.005)      # the fault's 1.2 s less the preflight
    fig = plot.figure([runs["tripped"]])
    for gid in ("run0:interlock:limit_switch", "run0:safe"):
        marks = lines_with(fig, gid)
        assert len(marks) == 3
        assert all(ln.get_xdata()[0] == pytest.approx(ev["t_s"], abs=1e-3) for ln in marks)
    # t_f (3.5 s) was never reached: not drawn; the title says how the run ended.
    assert run.meta["slew"]["slew_time_s"] > run["t_s"][-1]
    assert lines_with(fig, "run0:t_f") == []
    assert "stopped: limit_switch" in axes_by_gid(fig)["col0:angle"].get_title()
    assert top_labels(fig) == ["limit_switch · safe (0 V)"]     # one instant, one label
    # A finished run marks no stop.
    ok = plot.figure([runs["all"]])
    assert not [ln for ax in ok.axes for ln in ax.get_lines()
                if (ln.get_gid() or "").split(":")[1:2] in (["interlock"], ["safe"], ["stop"])]


def test_columns_per_run_and_overlay_on_shared_axes(runs):
    a, b = load(runs["all"]), load(runs["angle"])
    fig = plot.figure([runs["all"], runs["angle"]])
    axes = axes_by_gid(fig)
    assert set(axes) == {f"col{c}:{k}" for c in (0, 1) for k in ("angle", "strain_0", "command")}
    np.testing.assert_array_equal(one_line(fig, "run1:command").get_ydata(), b["command_v"])
    assert one_line(fig, "run1:angle").axes is axes["col1:angle"]
    assert "angle feedback" in axes["col1:angle"].get_title()
    assert "all strains" not in axes["col1:angle"].get_title()

    over = plot.figure([runs["all"], runs["angle"]], overlay=True)
    axes = axes_by_gid(over)
    assert set(axes) == {"col0:angle", "col0:strain_0", "col0:command"}
    data = [ln for ln in axes["col0:strain_0"].get_lines() if ln.get_gid().endswith(":strain_0")]
    assert [ln.get_gid() for ln in data] == ["run0:strain_0", "run1:strain_0"]
    np.testing.assert_allclose(data[1].get_ydata(), b["strain_0"] * 1e6, rtol=1e-12, atol=0)
    np.testing.assert_allclose(data[0].get_ydata(), a["strain_0"] * 1e6, rtol=1e-12, atol=0)
    (legend,) = over.legends
    texts = [t.get_text() for t in legend.get_texts()]
    assert len(texts) == 2 and "angle feedback" in texts[1] and "all strains" in texts[0]
    titled = plot.figure([runs["all"], runs["angle"]], overlay=True, titles=["A", "B"])
    assert [t.get_text() for t in titled.legends[0].get_texts()] == ["A", "B"]
    headed = plot.figure([runs["all"], runs["angle"]], titles=["A", "B"])
    title = axes_by_gid(headed)["col1:angle"].get_title().split("\n")
    assert title[0] == "B" and "steel-beam" in title[1] and title[2] == runs["angle"].name


def top_labels(fig) -> list[str]:
    """The markers' names above the top panel."""
    return [t.get_text() for t in axes_by_gid(fig)["col0:angle"].texts
            if t.get_gid() == "col0:marker"]


def test_a_controlled_stop_marks_the_interlock_and_the_safe_stop_after_its_ramp(runs):
    run = load(runs["ctrl_c"])
    dt = 1.0 / RATE_HZ
    fig = plot.figure([runs["ctrl_c"]])
    (stop,) = {ln.get_xdata()[0] for ln in lines_with(fig, "run0:interlock:interrupted")}
    (safe,) = {ln.get_xdata()[0] for ln in lines_with(fig, "run0:safe")}
    # The stop is seen in the tick after the one it was asked in; the safe stop a ramp later.
    assert stop == pytest.approx((CTRL_C_TICK + 1) * dt, abs=1e-9)
    assert safe == pytest.approx(stop + RAMP_S, abs=2 * dt)
    assert top_labels(fig) == ["interrupted", "safe (0 V)"]
    cmd = one_line(fig, "run0:command")
    ramp = (cmd.get_xdata() > stop) & (cmd.get_xdata() < safe)
    assert np.all(np.diff(np.abs(cmd.get_ydata()[ramp])) <= 1e-9)     # down to 0 V
    assert cmd.get_ydata()[-1] == 0.0 and run["amp_enabled"][-1] == False  # noqa: E712
    assert "stopped: interrupted" in axes_by_gid(fig)["col0:angle"].get_title()
    assert "t_f" not in " ".join(top_labels(fig))    # t_f (1.5 s) is past the stop


# --- the layout ----------------------------------------------------------------------------

def drawn_texts(fig) -> list[tuple[str, object]]:
    """Every text the figure draws, with its box on the canvas as Agg lays it out: titles, axis
    labels, the tick labels inside each view, offset texts, the markers' names, the figure's
    legend (an axes' legend is meant to sit inside its panel and is not listed)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    found = []
    for ax in fig.axes:
        items = [("title", ax.title), ("y label", ax.yaxis.label), ("x label", ax.xaxis.label),
                 ("y offset", ax.yaxis.get_offset_text()),
                 ("x offset", ax.xaxis.get_offset_text()),
                 *(("marker", t) for t in ax.texts)]
        for name, axis in (("y tick", ax.yaxis), ("x tick", ax.xaxis)):
            lo, hi = sorted(axis.get_view_interval())
            eps = (hi - lo) * 1e-9
            items += [(name, tick.label1) for tick in axis.get_major_ticks()
                      if lo - eps <= tick.get_loc() <= hi + eps]
        for what, text in items:
            if text.get_visible() and text.get_text().strip():
                found.append((f"{ax.get_gid()} {what}: {text.get_text()!r}",
                              text.get_window_extent(renderer)))
    found += [("figure legend", lg.get_window_extent(renderer)) for lg in fig.legends]
    return found


def overlap(a, b, air: float = 0.5) -> bool:
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > air) and (min(a.y1, b.y1) - max(a.y0, b.y0) > air)


@pytest.mark.parametrize("guess_left", [plot.GUESS_LEFT_PT, 20.0])
@pytest.mark.parametrize("case", ["three columns", "gauges and a stop", "controlled stop",
                                  "overlay", "volts window", "stopped runs side by side",
                                  "titles wider than their panels"])
def test_no_text_is_clipped_or_overlaps_another_or_a_panel(runs, case, guess_left,
                                                             monkeypatch):
    """The fixed geometry against the texts' own extents as the renderer lays them out: each
    inside the canvas, none over another, none (but a panel's own legend) over a panel. Also
    with the markers' names first placed for a left margin narrower than the tick labels need
    (it runs the path where they are placed again; these runs' markers are too far apart for
    the first placing to overlap on the final panels)."""
    monkeypatch.setattr(plot, "GUESS_LEFT_PT", guess_left)
    fig = {
        "three columns": lambda: plot.figure([runs["all"], runs["angle"], runs["all"]],
                                             titles=["Table 3 gains, feedback angle+root",
                                                     "Table 3 gains, feedback angle", "again"]),
        "gauges and a stop": lambda: plot.figure([runs["all"], runs["ctrl_c"]],
                                                 gauges=[0, 1, 2]),
        "controlled stop": lambda: plot.figure([runs["ctrl_c"]]),
        "overlay": lambda: plot.figure([runs["all"], runs["angle"], runs["ctrl_c"]],
                                       overlay=True),
        "volts window": lambda: plot.figure([runs["all"]], units="volts", t_from=0.2, t_to=1.0),
        # The longest titles (a stop's), and the markers' names at a panel's right end.
        "stopped runs side by side": lambda: plot.figure([runs["tripped"], runs["ctrl_c"],
                                                          runs["tripped"]]),
        "titles wider than their panels": lambda: plot.figure(
            [runs["all"], runs["angle"], runs["all"]],
            titles=["a caller's heading of many words, wider than the panel it heads, " * 3] * 3),
    }[case]()
    texts = drawn_texts(fig)
    kinds = {name.split(": ")[0].split(" ", 1)[1] for name, _ in texts if ": " in name}
    assert {"title", "y label", "x label", "y tick", "x tick"} <= kinds, kinds
    if case in ("gauges and a stop", "controlled stop", "overlay", "stopped runs side by side"):
        assert "marker" in kinds
    canvas = fig.bbox
    for name, box in texts:
        assert (box.x0 >= canvas.x0 - 0.5 and box.x1 <= canvas.x1 + 0.5
                and box.y0 >= canvas.y0 - 0.5 and box.y1 <= canvas.y1 + 0.5), \
            f"{name} clipped: {box} outside {canvas}"
    for i, (name, box) in enumerate(texts):
        for other, obox in texts[i + 1:]:
            assert not overlap(box, obox), f"{name} overlaps {other}"
        for ax in fig.axes:
            assert not overlap(box, ax.bbox), f"{name} over the panel {ax.get_gid()}"


# --- the command and the files ----------------------------------------------------------------

def test_cli_writes_png_next_to_the_run_and_prints_it(runs, capsys):
    target = runs["all"] / "plot.png"
    target.unlink(missing_ok=True)
    rc, out, err = run_cli(capsys, str(runs["all"]))
    assert rc == 0 and err == "" and out == f"wrote {target}\n"
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rc, out, err = run_cli(capsys, str(runs["all"]), str(runs["angle"]), "--json")
    assert rc == 0 and err == ""
    obj = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert obj["path"] == str(target) and obj["format"] == "png" and "first" in obj["note"]
    assert obj["panels"] == [f"{d.name}: {row}" for d in (runs["all"], runs["angle"])
                             for row in ("hub angle (deg)", "root strain (µε)",
                                         "motor command e_a (V)")]
    rc, out, err = run_cli(capsys, str(runs["all"]), str(runs["angle"]), "--overlay")
    assert rc == 0 and out == f"wrote {target} (next to the first of the 2 runs)\n"


def test_svg_and_pdf_by_extension_anything_else_refused(runs, capsys, tmp_path):
    for name, head in (("a.svg", b"<?xml"), ("a.PNG", b"\x89PNG")):
        rc, out, _ = run_cli(capsys, str(runs["angle"]), "--out", str(tmp_path / name))
        assert rc == 0 and out == f"wrote {tmp_path / name}\n"
        assert (tmp_path / name).read_bytes()[:len(head)] == head
    assert b"<svg" in (tmp_path / "a.svg").read_bytes()[:2000]
    result = plot.draw([runs["angle"]], tmp_path / "b.pdf", overlay=True)
    assert result.format == "pdf" and result.path == tmp_path / "b.pdf"
    assert (tmp_path / "b.pdf").read_bytes()[:5] == b"%PDF-"
    assert result.panels == ["overlay: hub angle (deg)", "overlay: root strain (µε)",
                             "overlay: motor command e_a (V)"]
    # The same run, the same bytes (no dates, SVG's ids from a fixed salt).
    again = plot.draw([runs["angle"]], tmp_path / "again.svg")
    assert again.path.read_bytes() == (tmp_path / "a.svg").read_bytes()
    again.path.unlink()
    for name in ("a.jpg", "a", "a.png.txt"):
        assert "extension" in bad(capsys, str(runs["angle"]), "--out", str(tmp_path / name))
        assert not (tmp_path / name).exists()
    assert "no such directory" in bad(capsys, str(runs["angle"]), "--out",
                                      str(tmp_path / "nowhere" / "a.png"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.PNG", "a.svg", "b.pdf"]


def test_works_without_a_display(runs, tmp_path):
    """A process with no DISPLAY and an interactive backend asked for (which pyplot would try and
    fail to load): the picture is still written, and pyplot is never imported."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "TkAgg"
    env["MPLCONFIGDIR"] = str(tmp_path / "mpl")
    out = tmp_path / "x.png"
    code = ("import sys\nfrom labrig import cli\n"
            f"rc = cli.main(['plot', {str(runs['angle'])!r}, '--out', {str(out)!r}])\n"
            "print('pyplot' if 'matplotlib.pyplot' in sys.modules else 'no pyplot')\n"
            "sys.exit(rc)\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines() == [f"wrote {out}", "no pyplot"]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- bad recordings -------------------------------------------------------------------------

def torn_copy(src: Path, dst: Path) -> Path:
    """A recording whose process died mid-run: the recorder's files as they stood before close,
    as tests/test_runs.py makes one."""
    rec = Recorder(src, {"t_s": "float64", "angle_rad": "float64"}, {"rig": {"name": "x"}},
                   flush_every_rows=1000, flush_every_s=10.0)
    for i in range(50):
        rec.append({"t_s": i / 1000.0, "angle_rad": 0.01 * i})
    rec.flush()
    shutil.copytree(src, dst)
    rec.close()
    return dst


def test_missing_torn_and_unreadable_recordings_are_one_line(runs, capsys, tmp_path):
    missing = tmp_path / "gone"
    assert f"{missing}: no such run directory" in bad(capsys, str(missing))
    # A name with a line break in it is named escaped: the error stays one line.
    assert "gone\\nerror: no such run directory" in bad(capsys, str(missing) + "\nerror")
    (tmp_path / "file").write_text("x")
    assert "not a run directory" in bad(capsys, str(tmp_path / "file"))
    assert "meta.json" in bad(capsys, str(tmp_path))                 # a directory, not a run
    torn = torn_copy(tmp_path / "live", tmp_path / "torn")
    err = bad(capsys, str(torn))
    assert f"{torn}: a torn recording" in err and "never finalised" in err
    cut_meta = tmp_path / "cut-meta"
    shutil.copytree(runs["angle"], cut_meta)
    with open(cut_meta / "meta.json", "r+b") as f:
        f.truncate(os.path.getsize(cut_meta / "meta.json") // 2)
    err = bad(capsys, str(cut_meta))
    assert str(cut_meta) in err and "meta.json" in err
    cut_schema = tmp_path / "cut-schema"
    shutil.copytree(runs["angle"], cut_schema)
    with open(cut_schema / "samples.arrows", "r+b") as f:
        f.truncate(100)
    err = bad(capsys, str(cut_schema))
    assert str(cut_schema) in err and "samples.arrows" in err
    # The first of several bad runs is named; nothing is written for any.
    err = bad(capsys, str(runs["angle"]), str(torn), "--out", str(tmp_path / "p.png"))
    assert "torn" in err and not (tmp_path / "p.png").exists()


def test_finalised_run_cut_after_the_fact_draws_what_survives(runs, tmp_path):
    cut = tmp_path / "cut"
    shutil.copytree(runs["angle"], cut)
    size = os.path.getsize(cut / "samples.arrows")
    with open(cut / "samples.arrows", "r+b") as f:
        f.truncate(size // 2)
    run = load(cut)
    assert run.meta["truncated"] and 0 < run.n_rows < run.meta["n_rows"]
    fig = plot.figure([cut])
    np.testing.assert_array_equal(one_line(fig, "run0:command").get_ydata(), run["command_v"])
    title = axes_by_gid(fig)["col0:angle"].get_title()
    assert f"truncated: {run.n_rows} of {run.meta['n_rows']} rows" in title


def test_volts_of_a_recording_without_them_is_one_line(capsys, tmp_path):
    d = tmp_path / "no-volts"
    cols = {"t_s": "float64", "angle_rad": "float64", "target_rad": "float64",
            "strain_0": "float64", "command_v": "float64"}
    rec = Recorder(d, cols, {"rig": {"name": "x", "wiring": {"pot_channel": 0,
                                                             "strain_channels": [1]}}})
    for i in range(20):
        rec.append({"t_s": i / 1000.0, "angle_rad": 0.01 * i, "target_rad": 0.2,
                    "strain_0": 1e-6 * i, "command_v": 1.0})
    rec.close()
    rc, out, _ = run_cli(capsys, str(d))                  # si: drawn
    assert rc == 0
    err = bad(capsys, str(d), "--units", "volts")
    assert str(d) in err and "'ai_0'" in err and "--units si" in err
