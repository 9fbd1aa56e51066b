"""What a user reads: run figures in data time with the volunteer band, metrics in deg/ms with
ISO grades, `headneck params`, `headneck animate`, --version, --help defaults, variant
matching, results.json contents, fit reporting (issue 19)."""
import csv
import io
import json
import math
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from orchestrator import cli, params
from orchestrator.cosim.master import Result
from orchestrator.experiments import metrics, plotting
from orchestrator.experiments.scenario import load, match_variant

ROOT = Path(__file__).resolve().parent.parent


def _cli(args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "orchestrator.cli"] + args, env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=600)


# --- metrics ------------------------------------------------------------------------------
def test_times_are_interpolated_not_quantised_to_the_recording_interval():
    """A first-order rise y = 1 - exp(-t/τ) sampled every 1 ms: 10-90 % rise τ ln 9 and the
    5 % settling time τ ln 20 in closed form; sample-exact metrics were off by up to 1 ms."""
    tau = 0.0437
    t = np.arange(0.0, 0.5, 1e-3)
    y = 1 - np.exp(-t / tau)
    assert metrics.rise_time(t, y, target=1.0) == pytest.approx(tau * math.log(9), abs=2e-5)
    assert metrics.settling_time(t, y, target=1.0) == pytest.approx(tau * math.log(20), abs=2e-5)
    # a peak between samples: y = cos(ω(t - t_p)) near t_p = 0.1234 s
    yp = np.cos(20.0 * (t - 0.1234))
    assert metrics.peak_time(t, yp, before=0.2) == pytest.approx(0.1234, abs=2e-5)


def test_shown_units_are_deg_and_ms():
    assert metrics.shown(math.pi, "rad") == pytest.approx((180.0, "deg"))
    assert metrics.shown(0.25, "s") == pytest.approx((250.0, "ms"))
    assert metrics.shown(3.0, "N.m") == (3.0, "N.m")


# --- run figures ---------------------------------------------------------------------------
def _fake_validation_result():
    t = np.arange(0.0, 1.3005, 1e-3)
    names = ["plant.phi", "plant.head_cg_x", "plant.head_cg_z", "plant.a_T1_x"]
    d = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in names])
    d["time"] = t
    d["plant.phi"] = np.where(t > 1.0, 1.1 * np.sin(np.clip(t - 1.0, 0, 0.3) * 9), 0.0)
    d["plant.head_cg_x"] = 0.02 + 0.1 * d["plant.phi"]
    d["plant.head_cg_z"] = 0.15 - 0.05 * d["plant.phi"]
    return Result(d, len(t), 1.0)


def test_validation_figure_is_in_data_time_with_the_volunteer_band_and_displacements():
    import matplotlib.pyplot as plt
    scn = load("validate_nbdl15").variant("calibrated-active")
    results = {"": _fake_validation_result()}
    layout = plotting.scenario_layout(scn)
    assert layout["time_offset"] == 1.0 and layout["volunteers"].name == "head_response.csv"
    panels = plotting.scenario_panels(scn, results)
    assert "displacement" in panels
    fig = plotting.family_figure(results, "t", panels, **layout)
    try:
        axes = fig.axes
        assert axes[-1].get_xlabel().startswith("data time [ms]")
        assert axes[-1].get_xlim() == pytest.approx((-50.0, 300.0))
        labels = {ax.get_ylabel(): [t.get_text() for t in ax.get_legend().get_texts()] for ax in axes}
        assert "volunteers mean ± SD" in labels["joint angle [deg]"]
        disp = labels["head CG displacement rel. T1 [mm] (Δ)"]
        assert "volunteers x mean ± SD" in disp and "volunteers z mean ± SD" in disp
        # the model's angle is drawn in degrees, at data time = model time - 1 s
        line = next(l for l in axes[0].get_lines() if l.get_label() == "φ (plant)")
        x, y = line.get_data()
        k = int(np.argmax(y))
        assert y[k] == pytest.approx(math.degrees(1.1), rel=1e-3) and x[0] == pytest.approx(-1000.0)
    finally:
        plt.close(fig)


def test_impact_nbdl15_has_the_band_too_and_the_step_has_neither():
    assert plotting.scenario_layout(load("impact_nbdl15"))["volunteers"] is not None
    step = plotting.scenario_layout(load("step"))
    assert step == {"time_offset": None, "volunteers": None}


def test_family_legend_names_every_run_and_every_signal():
    import matplotlib.pyplot as plt
    t = np.linspace(0, 1, 11)
    d = np.zeros(len(t), dtype=[("time", float), ("plant.phi", float), ("observer.phi_hat", float)])
    d["time"] = t
    runs = {f"K = {k}": Result(d, 11, 1.0) for k in (2, 3, 4)}
    fig = plotting.family_figure(runs, panels=("angle",))
    try:
        texts = [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
        assert texts == ["K = 2", "K = 3", "K = 4", "φ (plant)", "φ̂ (estimate)"]
    finally:
        plt.close(fig)


# --- command line ----------------------------------------------------------------------------
def test_variant_labels_match_ignoring_spacing_and_case_with_a_suggestion():
    scn = load("fig3_4_gain", stimuli=False)
    assert match_variant(scn, "k=2000") == "K = 2000"
    assert match_variant(scn, " K =  2000 ") == "K = 2000"
    with pytest.raises(Exception, match=r"did you mean 'K = 2000'"):
        match_variant(scn, "K = 2001")


def test_version_and_defaults_in_help(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert capsys.readouterr().out.startswith("headneck ")
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: lhs)" in text and "(default: inprocess)" not in text.replace(
        "inprocess: slave classes (default", "")


def test_refused_run_writes_no_files_and_results_json_has_metrics(tmp_path):
    bad = tmp_path / "bad"
    r = _cli(["run", "step", "--set", "plant.m_head=-5", "--stop", "0.01", "--mode", "inprocess",
              "--out", str(bad)], tmp_path)
    assert r.returncode == 1 and "m_head" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not bad.exists()         # no file, and the folder the command made is gone too
    good = tmp_path / "good"
    r = _cli(["run", "step", "--stop", "0.3", "--mode", "inprocess", "--out", str(good)], tmp_path)
    assert r.returncode == 0, r.stderr
    side = json.loads((good / "results.json").read_text())
    assert side["metrics"]["rise_time_10_90"]["unit"] == "s"
    assert 0.1 < side["metrics"]["rise_time_10_90"]["value"] < 0.3       # SI in the file
    assert side["fmus"] == {} and side["slave_sources"]["plant"]["class"] == "NeckPlant"
    assert side["parameter_files"] == []
    assert " ms" in r.stdout                                               # ms on the screen


# --- params --------------------------------------------------------------------------------
def test_params_lists_every_parameter_of_every_fmu_of_the_system():
    from orchestrator import build
    rows = params.table("closed_loop")
    for comp, model in (("plant", "NeckPlant"), ("delay", "DelayLine"),
                        ("observer", "NeckObserver"), ("controller", "SMCController")):
        cls = params._slave_class(model)
        want = [v.name for v in cls.INTERFACE if v.causality == "parameter"]
        assert [r.name for r in rows if r.component == comp] == want
    by = {f"{r.component}.{r.name}": r for r in rows}
    assert by["plant.m_head"].accepts == "finite, > 0" and by["plant.m_head"].unit == "kg"
    assert by["plant.joint_c"].accepts == "finite, >= 0"
    assert by["plant.joint_model"].accepts == "one of table, analytic"
    assert by["plant.joint_c"].physiological.startswith("5-60")
    assert "McGill" in by["plant.joint_c"].source and "docs/calibration.md" in by["plant.joint_c"].source
    assert by["plant.PEMAX_ext"].physiological.startswith("0.6 both muscles")   # `plant.PEMAX` per muscle
    assert "Thelen 2003" in by["plant.PEMAX_ext"].source
    assert by["observer.delay"].physiological.startswith("0.015-0.060")
    assert by["observer.delay_method"].physiological == "" if "observer.delay_method" in by else True
    assert params.table("closed_loop", "NeckPlant") == params.table("closed_loop", "plant")


def test_params_cli_csv_and_bad_component(tmp_path):
    r = _cli(["params", "controller", "--format", "csv"], tmp_path)
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(io.StringIO(r.stdout)))
    assert {row["name"] for row in rows} >= {"lam", "K", "Phi"}
    assert all(row["unit"] or row["accepts"].startswith("one of") for row in rows)
    r = _cli(["params", "neck"], tmp_path)
    assert r.returncode == 1 and "plant (NeckPlant)" in r.stderr


# --- animate ---------------------------------------------------------------------------------
def test_animation_head_is_where_the_plant_says(tmp_path):
    """The stick figure's head CG equals the plant's own head_cg_x/z output (lab axes, from T1)."""
    from orchestrator.experiments import animate, runner
    out = tmp_path / "run"
    runner.run("drop_damped", stop=0.2, mode="inprocess", out=out,
               record=["plant.phi", "plant.phi_dot", "plant.head_pitch", "plant.head_cg_x",
                       "plant.head_cg_z"])
    cols, side = animate.read_run(out)
    shots, pair = animate.frames(cols, side)
    assert pair is None
    assert np.allclose([s["cg"][0] for s in shots], cols["plant.head_cg_x"], atol=1e-12)
    assert np.allclose([s["cg"][1] for s in shots], cols["plant.head_cg_z"], atol=1e-12)
    gif = animate.animate(out, tmp_path / "a.gif", fps=10, speed=0.5)
    from PIL import Image
    assert Image.open(gif).n_frames == 5


def test_animation_detects_a_two_pivot_plant():
    from orchestrator.experiments import animate
    t = np.array([0.0, 0.1])
    cols = {"time": t, "plant.q1": np.array([0.0, 0.3]), "plant.q2": np.array([0.0, 0.2])}
    shots, pair = animate.frames(cols, {})
    assert pair == ("plant.q1", "plant.q2")
    assert shots[1]["head_pitch"] == pytest.approx(0.5)
    # the neck link follows q1 only, the head q1 + q2
    (px, pz), (tx, tz) = shots[1]["pivot"], shots[1]["top"]
    assert math.atan2(tx - px, tz - pz) == pytest.approx(0.3)


# --- fit ----------------------------------------------------------------------------------------
def test_fit_names_rating_and_cost_and_flags_bounds():
    from orchestrator.studies import fit
    from orchestrator.studies.study import parse_param
    ps = [parse_param("plant.joint_c=5:20"), parse_param("plant.vmax=0.3:1.3:log"),
          parse_param("plant.Fmax_ext=1200:3000")]
    near = fit.near_bounds(ps, [0.9953, 0.004, 0.5])
    assert [(n, side) for n, _, _, side in near] == [("plant.joint_c", "upper"),
                                                     ("plant.vmax", "lower")]
    assert near[0][1] == pytest.approx(19.93, abs=0.01) and near[0][2] == 20.0
    res = fit.FitResult({}, 0.535, 10, 1, False, [], [], objective="iso18571")
    assert res.rating == pytest.approx(0.465)
    assert "rating 0.4650 (poor)" in res.summary() and "1 - rating = 0.535" in res.summary()
