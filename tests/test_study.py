"""Parameter studies: parameter specs, SALib designs, analysis against known answers,
sweeps on the default LocalCluster, resume after SIGKILL, lazy imports."""
import csv
import io
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from orchestrator.studies import study
from orchestrator.progress import Progress

ROOT = Path(__file__).resolve().parent.parent


def _env(tmp=None):
    """The subprocess environment; ``tmp``: its TMPDIR, for a process the test kills or ends
    with os._exit (no exit handler removes its FMU folders: they stay in the test's folder,
    not in the machine's /tmp)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
    if tmp is not None:
        env["TMPDIR"] = str(tmp)
    return env


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --- parameters and designs --------------------------------------------------------------
def test_parse_param_forms_and_errors():
    p = study.parse_param("controller.lam=20:40")
    assert (p.name, p.low, p.high, p.log, p.discrete) == ("controller.lam", 20.0, 40.0, False, False)
    p = study.parse_param("plant.max_substep=1e-5:1e-3:log")
    assert p.log and p.bounds() == [-5.0, -3.0] and math.isclose(p.value(-4.0), 1e-4)
    p = study.parse_param("plant.joint_model=table,analytic")
    assert p.values == ("table", "analytic") and p.value(1.7) == "analytic"
    assert study.parse_param("observer.K2=160,320").values == (160, 320)
    for bad, says in (("lam=1:2", "C.P=LOW:HIGH"), ("controller.lam=2:1", "LOW < HIGH"),
                      ("controller.lam=0:1:log", "LOW > 0"), ("controller.lam=a:b", "numbers"),
                      ("controller.lam=1,1", "repeated"), ("controller.lam=1:2:lin", "expected")):
        with pytest.raises(ValueError, match=says) as err:
            study.parse_param(bad)
        assert bad in str(err.value)


@pytest.mark.parametrize("method, samples, runs", [("lhs", 7, 7), ("sobol", 4, 4 * (2 * 3 + 2)),
                                                   ("morris", 3, 3 * (3 + 1)), ("grid", 20, 2 * 3 * 3)])
def test_design_sizes_and_ranges(method, samples, runs):
    params = [study.parse_param(t) for t in ("a.x=1,2", "a.y=0:1", "a.z=1e-3:1e-1:log")]
    spec = study.Study("step", params, method=method, samples=samples, seed=5)
    X, points = study.design(spec)
    assert len(points) == runs == study.run_count(spec)
    for pt in points:
        assert pt["a.x"] in (1, 2) and 0 <= pt["a.y"] <= 1 and 1e-3 <= pt["a.z"] <= 1e-1
    assert study.design(spec)[1] == points               # the seed fixes the design
    if method == "grid":
        assert sorted({pt["a.y"] for pt in points}) == [0.0, 0.5, 1.0]
        assert sorted({round(math.log10(pt["a.z"]), 9) for pt in points}) == [-3.0, -2.0, -1.0]


# --- the analysis against known answers ---------------------------------------------------------
def ishigami(p, a=7.0, b=0.1):
    """SALib's Ishigami test function (Ishigami & Homma 1990) on [-pi, pi]^3."""
    x1, x2, x3 = p["f.x1"], p["f.x2"], p["f.x3"]
    return {"y": math.sin(x1) + a * math.sin(x2) ** 2 + b * x3 ** 4 * math.sin(x1)}


def ishigami_indices(a=7.0, b=0.1):
    """Analytic first-order and total Sobol indices of the Ishigami function."""
    pi = math.pi
    v1 = 0.5 * (1 + b * pi ** 4 / 5) ** 2
    v2 = a ** 2 / 8
    v13 = b ** 2 * pi ** 8 * (1 / 18 - 1 / 50)
    var = v1 + v2 + v13
    return {"f.x1": (v1 / var, (v1 + v13) / var), "f.x2": (v2 / var, v2 / var),
            "f.x3": (0.0, v13 / var)}


def test_ishigami_sobol_indices_within_their_confidence_intervals(tmp_path):
    pi = math.pi
    spec = study.Study("ishigami", [study.parse_param(f"f.x{i}={-pi}:{pi}") for i in (1, 2, 3)],
                       method="sobol", samples=1024, seed=3, metrics=["y"])
    res = study.sweep(spec, tmp_path, evaluator=ishigami, command="test", progress=False,
                      log=lambda *a: None)
    assert len(res.rows) == 1024 * 8 and not res.failed
    exact = ishigami_indices()
    assert [r["parameter"] for r in res.sensitivity] == ["f.x1", "f.x2", "f.x3"]
    for r in res.sensitivity:
        s1, st = exact[r["parameter"]]
        assert abs(r["S1"] - s1) <= r["S1_conf"], r
        assert abs(r["ST"] - st) <= r["ST_conf"], r
        assert r["ST_conf"] < 0.1                      # and the intervals are informative
    assert (tmp_path / "sensitivity.csv").exists() and (tmp_path / "sensitivity_y.png").exists()
    assert len(_rows(tmp_path / "sensitivity.csv")) == 3


def test_morris_screens_out_the_inert_input(tmp_path):
    """Morris on y = 3 a + b^2 (c unused): mu*(c) = 0, mu*(a) = 3 per unit of its range."""
    spec = study.Study("toy", [study.parse_param(t) for t in ("t.a=0:1", "t.b=0:1", "t.c=0:1")],
                       method="morris", samples=10, seed=2, metrics=["y"])
    res = study.sweep(spec, tmp_path, evaluator=lambda p: {"y": 3 * p["t.a"] + p["t.b"] ** 2},
                      command="test", progress=False, log=lambda *a: None)
    mu = {r["parameter"]: r["mu_star"] for r in res.sensitivity}
    assert mu["t.c"] == 0.0 and math.isclose(mu["t.a"], 3.0) and 0 < mu["t.b"] < 2


def test_failed_runs_stop_the_analysis_and_are_named(tmp_path):
    def f(p):
        if p["t.a"] > 0.8:
            raise ValueError("refused")
        return {"y": p["t.a"] + p["t.b"]}
    spec = study.Study("toy", [study.parse_param("t.a=0:1"), study.parse_param("t.b=0:1")],
                       method="sobol", samples=8, seed=1, metrics=["y"])
    res = study.sweep(spec, tmp_path, evaluator=f, command="t", progress=False, log=lambda *a: None)
    assert res.failed and not res.sensitivity and not (tmp_path / "sensitivity.csv").exists()
    assert f"run {res.failed[0]} (failed: ValueError: refused)" in res.notes[0]
    assert len(_rows(tmp_path / "runs.csv")) == len(res.rows) == 8 * 6


def test_step_rise_time_sensitivity_on_the_local_cluster(tmp_path):
    """Sobol on the step scenario (default LocalCluster): the sliding-surface bandwidth
    controller.lam dominates the rise time; plant.max_substep cannot affect it: the
    plant integrates each 50 µs communication step in ceil(h / max_substep) RK4
    substeps, which is one substep for every max_substep >= 50 µs, so every run is
    bit-identical in it and its ST must be 0."""
    spec = study.Study("step", [study.parse_param("controller.lam=25:40"),
                                study.parse_param("plant.max_substep=5e-5:1e-3:log")],
                       method="sobol", samples=4, seed=7, metrics=["rise_time_10_90"], stop=0.3)
    res = study.sweep(spec, tmp_path, command="test", progress=False, log=lambda *a: None)
    assert not res.failed and len(res.rows) == 4 * 6
    st = {r["parameter"]: r["ST"] for r in res.sensitivity}
    assert abs(st["plant.max_substep"]) < 1e-9
    assert st["controller.lam"] > 0.5
    rise = [r["rise_time_10_90"] for r in res.rows]
    assert all(0.1 < x < 0.3 for x in rise) and max(rise) > min(rise)
    data = __import__("json").loads((tmp_path / "study.json").read_text())
    assert data["study"]["scenario"] == "step" and data["study"]["seed"] == 7
    from orchestrator import build
    assert set(data["fmus"]) == {src.name for src in build.FMUS} >= {
        "NeckPlant", "DelayLine", "NeckObserver", "SMCController"}
    assert data["runs"] == data["finished"] == 24 and data["headneck_version"]


# --- resume ----------------------------------------------------------------------------------
SWEEP = ["sweep", "step", "--param", "controller.lam=20:40", "--param", "controller.K=3000:9000",
         "--method", "lhs", "--samples", "10", "--seed", "4", "--metric", "final_value",
         "--stop", "0.05", "--workers", "1"]


def _comparable(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_resume_after_sigkill_gives_the_uninterrupted_table(tmp_path):
    cli = [sys.executable, "-m", "orchestrator.cli"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen(cli + SWEEP + ["--out", str(killed)], env=_env(tmp_path), cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    runs = killed / "runs.csv"
    deadline = time.time() + 120
    while time.time() < deadline:                 # wait for a few finished rows
        if runs.exists() and len(runs.read_text().splitlines()) >= 4:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)           # the CLI and its cluster's processes
    proc.wait()
    kept = _rows(runs)
    assert 3 <= len(kept) < 10, "the sweep was not killed mid-way"
    r = subprocess.run(cli + SWEEP + ["--out", str(killed), "--resume"], env=_env(), cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{len(kept)} already done, {10 - len(kept)} to run" in r.stderr
    resumed = _rows(runs)
    for row in kept:                              # finished runs were not run again
        assert row in resumed
    whole = tmp_path / "whole"
    r = subprocess.run(cli + SWEEP + ["--out", str(whole)], env=_env(), cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert _comparable(resumed) == _comparable(_rows(whole / "runs.csv"))
    assert [row["run"] for row in resumed] == [str(i) for i in range(10)]
    r = subprocess.run(cli + SWEEP[:-2] + ["--workers", "1", "--out", str(whole)], env=_env(),
                       cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "exists: add --resume" in r.stderr and "Traceback" not in r.stderr


def test_bad_sweep_input_is_one_clear_line(tmp_path):
    cli = [sys.executable, "-m", "orchestrator.cli", "sweep", "step"]
    # a malformed --param is bad usage (2), like --set without '='; an unknown metric is bad input (1)
    for args, code, says in ((["--param", "controller.lam=40:20"], 2, "LOW < HIGH"),
                             (["--param", "controller.lam=20:40", "--metric", "rise"], 1,
                              "--metric rise: not a metric of scenario step")):
        r = subprocess.run(cli + args + ["--out", str(tmp_path / "x")], env=_env(), cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == code and says in r.stderr and "Traceback" not in r.stderr, r.stderr


# --- progress and imports ---------------------------------------------------------------------
def test_progress_writes_plain_lines_off_a_terminal():
    out = io.StringIO()
    p = Progress(4, "sweep", tty=False, every=0.0, stream=out)
    for _ in range(4):
        p.update(1, note="run")
    p.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and lines[-1].startswith("sweep: 4/4 runs (100 %)")
    assert "/s" in lines[-1] and "left" in lines[-1]


def test_run_step_imports_no_study_libraries(tmp_path):
    # numba is not on the list: the FMUs' compiled kernels (issue 12) are numba by design
    code = ("import sys; from orchestrator import cli; "
            f"cli.main(['run', 'step', '--stop', '0.01', '--out', {str(tmp_path)!r}]); "
            "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'dask', 'distributed', "
            "'SALib', 'tqdm', 'objective_rating_metrics', 'dtwalign'}); "
            "print('HEAVY', heavy); import os; os._exit(0)")
    r = subprocess.run([sys.executable, "-c", code], env=_env(tmp_path), cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert "HEAVY []" in r.stdout, r.stdout + r.stderr


def test_run_one_statuses(tmp_path):
    """ok; limit (a scenario limit crossed: the step leaves a +-0.1 rad band); failed (the
    plant refuses a time constant at initialisation) -- each with its message, no raise."""
    text = (ROOT / "orchestrator" / "scenarios" / "step.toml").read_text()
    narrow = tmp_path / "narrow_step.toml"
    narrow.write_text(text.replace('limits = { "plant.phi" = [-3.0, 3.0] }',
                                   'limits = { "plant.phi" = [-0.1, 0.1] }'))
    ok = study.run_one("step", {}, stop=0.02)
    assert ok["status"] == "ok" and set(ok["metrics"]) >= {"final_value", "overshoot"}
    lim = study.run_one(str(narrow), {}, stop=0.3)
    assert lim["status"] == "limit" and "plant.phi" in lim["message"] and not lim["metrics"]
    bad = study.run_one("step", {"plant.tau_act": -0.01}, stop=0.02)
    assert bad["status"] == "failed" and "tau_act = -0.01" in bad["message"]


def test_a_sweep_with_no_good_run_fails_and_a_bad_out_fails_before_any_run(tmp_path):
    cli = [sys.executable, "-m", "orchestrator.cli"]
    r = subprocess.run(cli + ["sweep", "step", "--param", "controller.lam=20:40", "--samples", "2",
                              "--stop", "0.01", "--workers", "1", "--set", "plant.m_head=-5",
                              "--out", str(tmp_path / "s")],
                       env=_env(), cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert r.returncode == 1 and "no run succeeded" in r.stderr and "m_head" in r.stderr, r.stderr
    assert (tmp_path / "s" / "runs.csv").exists()           # the rows are kept
    # a misspelt name fails before any cluster starts, with the closest names
    r = subprocess.run(cli + ["sweep", "step", "--param", "controller.lamb=20:40", "--samples", "2",
                              "--set", "plant.nope=3", "--out", str(tmp_path / "n")],
                       env=_env(), cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert r.returncode == 1 and "did you mean controller.lam" in r.stderr, r.stderr
    assert "'plant.nope'" in r.stderr and not (tmp_path / "n" / "runs.csv").exists()
    (tmp_path / "file").write_text("")
    for cmd in (["sweep", "step", "--param", "controller.lam=20:40"],
                ["fit", "step", "--param", "plant.joint_c=5:20", "--signal", "plant.phi",
                 "--target", f"{tmp_path / 'none.csv'}:a:b"]):
        r = subprocess.run(cli + cmd + ["--out", str(tmp_path / "file")], env=_env(), cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 1 and "--out" in r.stderr and "Traceback" not in r.stderr, r.stderr


# --- resume provenance, bounded values, atomic files, figure units (issues 18, 19) -----------
def _toy(samples=4):
    return study.Study("toy", [study.parse_param("t.a=0:1")], method="lhs", samples=samples,
                       seed=1, metrics=["y"])


def _toy_f(p):
    return {"y": 2 * p["t.a"]}


def _quiet(**kw):
    return dict(command="t", progress=False, log=lambda *a: None, **kw)


def test_resume_refuses_rows_of_other_code_unless_resume_any(tmp_path):
    import json
    first = study.sweep(_toy(), tmp_path, evaluator=_toy_f, **_quiet())
    rows = (tmp_path / "runs.csv").read_text().splitlines(keepends=True)
    (tmp_path / "runs.csv").write_text("".join(rows[:3]))      # two runs done
    data = json.loads((tmp_path / "study.json").read_text())
    study.write_json(dict(data, code_sha256="f" * 64), tmp_path / "study.json")
    with pytest.raises(ValueError, match="recorded by other code or FMUs") as err:
        study.sweep(_toy(), tmp_path, evaluator=_toy_f, resume=True, **_quiet())
    assert str(tmp_path / "runs.csv") in str(err.value) and "ffffffffffff" in str(err.value)
    kept = study.sweep(_toy(), tmp_path, evaluator=_toy_f, resume=True, resume_any=True,
                       **_quiet())
    assert _comparable(kept.rows) == _comparable(first.rows)


def test_a_long_value_is_cut_in_runs_csv_and_study_json(tmp_path):
    """A 100 kB value echoed in a run's message and in the study (base, command) is cut to
    a bounded text that says how long it was."""
    long = "x" * 100_000

    def f(p):
        raise ValueError(f"parameter t.s = {long!r} refused")
    spec = _toy(2)
    spec.base = {"t.s": long}
    study.sweep(spec, tmp_path, evaluator=f, progress=False, log=lambda *a: None,
                command=f"headneck sweep toy --set t.s={long}")
    csv_text = (tmp_path / "runs.csv").read_text()
    json_text = (tmp_path / "study.json").read_text()
    message = f"ValueError: parameter t.s = {long!r} refused"
    assert len(csv_text) < 5000 and f"({len(message)} characters)" in csv_text
    assert len(json_text) < 20000 and "(100000 characters, sha256 " in json_text
    assert "(100029 characters, sha256 " in json_text                  # the command


def test_a_failed_write_leaves_no_temporary_file(tmp_path):
    """A full disk (RLIMIT_FSIZE) while study.json is written: the error names the file,
    and neither study.json nor a study.json.tmp is left."""
    code = ("import resource, signal; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (500, 500)); "
            "from orchestrator.studies import study; "
            f"study.write_json({{'x': 'y' * 2000}}, {str(tmp_path / 'study.json')!r})")
    r = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode != 0 and f"cannot write {tmp_path / 'study.json'}" in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []


def _figure(monkeypatch, draw):
    """The figure ``draw()`` saves (kept when plt.close is called)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    kept = []
    monkeypatch.setattr(plt, "close", lambda fig=None: kept.append(fig))
    draw()
    return kept[0]


def test_study_figures_label_their_axes_with_units(tmp_path, monkeypatch):
    """Parameter units from the FMUs' interface tables (controller.lam 1/s, plant.max_substep
    s), metric units from the scenario (rise time s, final value rad: its signal's unit)."""
    spec = study.Study("step", [study.parse_param("controller.lam=20:40"),
                                study.parse_param("plant.max_substep=1e-5:1e-3:log")],
                       method="sobol", samples=4)
    units = study.units(spec)
    assert units["controller.lam"] == "1/s" and units["plant.max_substep"] == "s"
    assert units["rise_time_10_90"] == "s" and units["final_value"] == "rad"
    assert units["overshoot"] == "%"
    rows = [{"run": 0, "status": "ok", "controller.lam": 30.0, "plant.max_substep": 1e-4,
             "final_value": 0.5}]
    fig = _figure(monkeypatch, lambda: study.plot_scatter(rows, spec.params, "final_value",
                                                          tmp_path / "s.png", units))
    # a person reads the figures: rad and s shown as deg and ms (the files keep SI)
    assert [ax.get_xlabel() for ax in fig.axes] == ["controller.lam [1/s]",
                                                    "plant.max_substep [ms]"]
    assert fig.axes[0].get_ylabel() == "final_value [deg]"
    sens = [{"metric": "final_value", "parameter": n, "mu_star": 1.0, "mu_star_conf": 0.1,
             "mu": 1.0, "sigma": 0.2} for n in spec.names]
    fig = _figure(monkeypatch, lambda: study.plot_indices(sens, "final_value",
                                                          tmp_path / "m.png", units))
    ax = fig.axes[0]
    assert "[deg]" in ax.get_ylabel()
    assert [t.get_text() for t in ax.get_xticklabels()] == ["controller.lam [1/s]",
                                                           "plant.max_substep [ms]"]
    sens = [{"metric": "final_value", "parameter": n, "S1": 0.5, "S1_conf": 0.1, "ST": 0.5,
             "ST_conf": 0.1} for n in spec.names]
    fig = _figure(monkeypatch, lambda: study.plot_indices(sens, "final_value",
                                                          tmp_path / "i.png", units))
    assert fig.axes[0].get_ylabel().endswith("[-]")
