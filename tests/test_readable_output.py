"""What a person reads is in deg and ms, files keep SI with their units described, and
the report's data files carry readable names (issue #28).

The sweep and the report are run for real (a small Morris sweep of `step`, the report
of `fig4_8_setpoints`, whose labels carry signs); the shown values are checked against
the SI values the same run wrote to its files, converted independently here.
"""
import csv
import json
import math
import os
from pathlib import Path
import re
import subprocess
import sys

import pytest

from orchestrator.experiments import report
from orchestrator.experiments.scenario import available, load

ROOT = Path(__file__).resolve().parents[1]
TO_SHOWN = {"rad": ("deg", 180.0 / math.pi), "s": ("ms", 1000.0)}   # what people read


def _headneck(args, cwd):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_sweep_prints_morris_effects_in_deg_and_ms_and_files_keep_si(fmus, tmp_path):
    out = _headneck(["sweep", "step", "--param", "controller.lam=20:40", "--param",
                     "plant.joint_c=5:20", "--method", "morris", "--samples", "10", "--stop",
                     "0.5", "--workers", "1", "--out", str(tmp_path / "s")], tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    units = json.loads((tmp_path / "s" / "study.json").read_text())["units"]
    assert units["runs.csv"]["final_value"] == "rad"            # SI, described in study.json
    assert units["runs.csv"]["rise_time_10_90"] == "s" and units["runs.csv"]["wall_s"] == "s"
    assert "Morris" in units["sensitivity.csv"]
    with open(tmp_path / "s" / "sensitivity.csv") as f:
        rows = list(csv.DictReader(f))
    checked = 0
    for r in rows:
        unit = units["runs.csv"][r["metric"]]
        shown, factor = TO_SHOWN.get(unit, (unit, 1.0))
        line = next(ln for ln in out.stdout.splitlines()
                    if ln.split()[:1] == [r["metric"]] and f" {r['parameter']} " in ln)
        if unit in TO_SHOWN:
            assert f"{r['metric']} [{shown}]" in line, line
            checked += 1
        printed = float(re.search(r"mu_star\s+(\S+)", line)[1])
        assert printed == pytest.approx(float(r["mu_star"]) * factor, rel=5.1e-3), line  # 3 digits
    assert checked >= 4             # rise, settling [ms]; final value, residual p2p [deg]


@pytest.fixture(scope="module")
def setpoints_report(fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    from orchestrator.studies.engine import Engine
    with Engine(workers=1) as eng:          # the report is given its engine (cli.py builds it)
        path, runs, _ = report.generate(out, eng, names=["fig4_8_setpoints"],
                                        searches=False, log=lambda *a, **k: None,
                                        progress=False)
    return out, path.read_text(), runs


def test_report_tables_show_deg_and_ms(setpoints_report):
    """rise_time_10_90 is in s in the runs (and the data files); the table shows ms."""
    _, text, runs = setpoints_report
    header = next(ln for ln in text.splitlines() if ln.startswith("| run |"))
    assert "rise_time_10_90 [ms]" in header and "overshoot [%]" in header, header
    columns = [c.strip() for c in header.strip("|").split("|")]
    k = columns.index("rise_time_10_90 [ms]")
    for r in runs:
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| {r.variant} |"))
        cell = float(row.strip("|").split("|")[k])
        assert cell == pytest.approx(r.metrics["rise_time_10_90"] * 1000.0, rel=1e-3), row


def test_search_tables_show_deg_and_ms():
    rows = [{"lam": 20.0, "K": 1778.0, "p2p": 0.001, "rise": 0.1234}]
    text = report.search_delay_text(rows, rows[0])
    assert "residual p2p [deg]" in text and "rise 10-90 % [ms]" in text
    assert "| 0.0573 | 123 |" in text and "(rise 123 ms)" in text


def test_report_data_files_are_named_as_report_md_says(setpoints_report):
    out, text, runs = setpoints_report
    names = sorted(p.name for p in (out / "data").glob("*.csv"))
    assert "fig4_8_setpoints__minus0.25-rad.csv" in names
    assert "fig4_8_setpoints__plus0.25-rad.csv" in names
    assert len(names) == len(runs)
    promised = re.findall(r"`data/([^`]+\.csv)`", text)
    assert "validate_nbdl15__two-pivot-passive.csv" in promised
    assert "fig4_8_setpoints__minus0.25-rad.csv" in promised
    for name in names:
        assert re.fullmatch(r"fig4_8_setpoints__[A-Za-z0-9.+-]+\.csv", name), name


def test_every_shipped_variant_gets_its_own_readable_data_name():
    for name in available():
        labels = [v["label"] for v in load(name, stimuli=False).variants]
        files = [report.data_name(name, lab) for lab in labels]
        assert len(set(files)) == len(files), (name, labels, files)
        for lab, f in zip(labels, files):
            assert re.fullmatch(rf"{name}__[A-Za-z0-9.-]+\.csv", f), f
            if re.fullmatch(r"[A-Za-z0-9-]+", lab):       # hyphenated words stay as written
                assert f == f"{name}__{lab}.csv"
    assert report.data_name("step", "") == "step.csv"


def test_archive_readme_names_the_platforms_its_fmus_carry(fmus, tmp_path):
    """Read from the FMUs inside the archive (pythonfmu ships linux64 and win64 wrappers):
    the README names each platform all of them carry, and says "only" of none."""
    import io
    import zipfile
    ssp = tmp_path / "step.ssp"
    out = _headneck(["export", "step", "--out", str(ssp)], tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    with zipfile.ZipFile(ssp) as z:
        text = z.read("README.txt").decode()
        carried = None
        for name in z.namelist():
            if name.endswith(".fmu"):
                with zipfile.ZipFile(io.BytesIO(z.read(name))) as fmu:
                    found = {n.split("/")[1] for n in fmu.namelist()
                             if n.startswith("binaries/") and n.count("/") >= 2}
                carried = found if carried is None else carried & found
    assert carried and "linux64" in carried
    host = " ".join(text.split("What a host needs", 1)[1].split())
    for platform in carried:
        assert f"binaries/{platform}" in host, host[:400]
    if len(carried) > 1:
        assert "only" not in host.split("CPython")[0], host[:400]


def test_fit_names_each_number_cost_rating_and_window(fmus, tmp_path):
    """`fit --objective iso18571`: each generation prints the cost beside the rating it
    stands for (cost = 1 - rating), the summary the rating, the cost and the fit's window
    in model time; a scenario's own ISO metric names its window in data time."""
    (tmp_path / "target.csv").write_text("time,phi\n" + "".join(
        f"{k * 0.01:g},{0.5 * (1 - math.exp(-k * 0.01 / 0.05))}\n" for k in range(31)))
    out = _headneck(["fit", "step", "--param", "plant.joint_c=5:20", "--signal", "plant.phi",
                     "--target", "target.csv:time:phi", "--objective", "iso18571", "--popsize",
                     "2", "--maxiter", "2", "--stop", "0.3", "--workers", "1", "--out", "f"],
                    tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    err = out.stderr.replace("\r", "\n")
    assert "best iso18571" not in err
    gens = re.findall(r"generation \d+: best cost (\S+) \(= 1 - ISO/TS 18571 rating (\S+)\)", err)
    assert gens, err[-2000:]
    for cost, rating in gens:
        assert float(cost) + float(rating) == pytest.approx(1.0, abs=1e-3)
    data = json.loads((tmp_path / "f" / "study.json").read_text())
    m = re.search(r"best ISO/TS 18571 overall rating (\S+) \(\w+\) of plant\.phi over model "
                  r"time 0-300 ms \(the fit's window\); cost minimised = 1 - rating = (\S+);",
                  out.stdout)
    assert m, out.stdout
    assert float(m[1]) == pytest.approx(data["rating"], abs=1e-4)
    assert float(m[2]) == pytest.approx(data["cost"], rel=1e-3)


def test_a_runs_iso_metric_names_its_part_and_window(capsys):
    from orchestrator.cli import print_metrics
    print_metrics([("iso_rotation", 0.425, "1", {"kind": "iso18571", "options": {
        "window": [0.0, 0.3], "part": "overall"}}), ("iso_x_phase", 0.9, "1", {
            "kind": "iso18571", "options": {"window": [0.05, 0.2], "part": "phase"}})])
    text = capsys.readouterr().out
    assert "0.425   ISO/TS 18571 overall rating over data time 0-300 ms" in text
    assert "ISO/TS 18571 phase rating over data time 50-200 ms" in text


@pytest.mark.parametrize("variant, plant", [("calibrated-passive", "one-pivot"),
                                            ("two-pivot-passive", "two-pivot")])
def test_archive_readme_names_the_plant_it_holds(fmus, tmp_path, variant, plant):
    """The README's first sentence names the model of the FMUs inside (it said "one-pivot"
    for a HeadNeckPlant archive too)."""
    import zipfile
    from orchestrator.export import export
    ssp = tmp_path / "v.ssp"
    export("validate_nbdl15", ssp, variant=variant)
    with zipfile.ZipFile(ssp) as z:
        text = z.read("README.txt").decode()
        held = {n for n in z.namelist() if n.endswith("Plant.fmu")}
    assert f"the {plant} neuromuscular head-neck model" in text, text[:400]
    assert held == {"resources/" + ("NeckPlant.fmu" if plant == "one-pivot" else "HeadNeckPlant.fmu")}
