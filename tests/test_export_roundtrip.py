"""Faithful SSP export: validated parameters, typed values, units, a default experiment,
one ParameterSet layout that headneck, libcosim and ecos all apply completely."""
import json
import os
from pathlib import Path
import subprocess
import sys
import zipfile

from fmpy import read_model_description
from fmpy.ssp.ssd import validate_tree
from lxml import etree
import numpy as np
import pytest

from orchestrator.experiments import runner
from orchestrator.export import export
from orchestrator.experiments.scenario import load

ROOT = Path(__file__).resolve().parents[1]
SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
SSC = "{http://ssp-standard.org/SSP1/SystemStructureCommon}"
SSV = "{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
# two components' parameters changed, given as integers as the CLI parses "--set observer.K2=320"
OVERRIDES = {"observer.K2": 320, "controller.lam": 12}
N_MS = 300


@pytest.fixture(scope="module")
def archive(fmus, tmp_path_factory):
    return export("step", tmp_path_factory.mktemp("rt") / "step.ssp", OVERRIDES)


def _ssd(archive):
    with zipfile.ZipFile(archive) as z:
        return etree.fromstring(z.read("SystemStructure.ssd"))


def test_a_parameter_the_fmu_refuses_fails_at_export_time(fmus, tmp_path):
    out = tmp_path / "bad.ssp"
    with pytest.raises(ValueError, match=r"plant.*m_head = -5\.0: expected a finite value > 0"):
        export("step", out, {"plant.m_head": -5})
    assert not out.exists()
    with pytest.raises(ValueError, match=r"delay.order = 2\.5: expected a whole number"):
        export("step", out, {"delay.order": 2.5})
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cli = subprocess.run([sys.executable, "-m", "orchestrator.cli", "export", "step", "--out",
                          str(out), "--set", "plant.m_head=-5"], cwd=ROOT, env=env,
                         capture_output=True, text=True)
    assert cli.returncode == 1 and "m_head = -5.0" in cli.stderr
    assert "Traceback" not in cli.stderr and not out.exists()


def test_exported_ssd_is_schema_valid_typed_with_units_and_a_default_experiment(archive, fmus):
    root = _ssd(archive)
    validate_tree(root, "SystemStructureDescription.xsd")       # fmpy's copy of the SSP 1.0 schema
    values = {}
    set_names = set()
    for comp in root.iter(f"{SSD}Component"):
        for ps in comp.iter(f"{SSV}ParameterSet"):
            set_names.add(ps.get("name"))
            for p in ps.iter(f"{SSV}Parameter"):
                values[(comp.get("name"), p.get("name"))] = (p[0].tag[len(SSV):], p[0].get("value"))
    assert values[("observer", "K2")] == ("Real", "320.0")
    assert values[("controller", "lam")] == ("Real", "12.0")
    assert len(set_names) == 1                  # one name: ecos applies all of them at once
    # every Real connector carries the unit its FMU declares, defined under ssd:Units
    defined = {u.get("name") for u in root.find(f"{SSD}Units")}
    with zipfile.ZipFile(archive) as z:
        sources = {c.get("name"): c.get("source") for c in root.iter(f"{SSD}Component")}
        checked = 0
        for comp in root.iter(f"{SSD}Component"):
            z.extract(sources[comp.get("name")], archive.parent)
            md = read_model_description(str(archive.parent / sources[comp.get("name")]))
            unit_of = {v.name: v.unit for v in md.modelVariables}
            for con in comp.iter(f"{SSD}Connector"):
                real = con.find(f"{SSC}Real")
                if real is not None and unit_of.get(con.get("name")):
                    assert real.get("unit") == unit_of[con.get("name")], con.get("name")
                    assert real.get("unit") in defined
                    checked += 1
    assert checked > 10
    exp = root.find(f"{SSD}DefaultExperiment")
    assert float(exp.get("startTime")) == 0.0 and float(exp.get("stopTime")) == load("step").stop


def _foreign(tool, archive, module):
    try:
        __import__(module)
    except (ImportError, OSError) as err:        # ecospy without Debian's libtbb12: OSError
        pytest.skip(f"{module} is not importable: {err}")
    from orchestrator.cosim.ssp import PARAMETER_SET
    run = subprocess.run([sys.executable, str(ROOT / "tests" / "foreign_hosts.py"), tool,
                          str(archive), str(N_MS), PARAMETER_SET],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    return np.array(json.loads(run.stdout))


@pytest.fixture(scope="module")
def headneck_jacobi(archive):
    """headneck's Jacobi trajectory of the scenario with the overrides (not from the
    archive), and the one without them."""
    kw = dict(stop=N_MS / 1000, algorithm="jacobi", record=["plant.phi"], stimuli_via="fmu")
    ours = runner.run("step", overrides=OVERRIDES, **kw).result["plant.phi"][1:]
    default = runner.run("step", **kw).result["plant.phi"][1:]
    back = runner.run(str(archive), stop=N_MS / 1000, algorithm="jacobi",
                      record=["plant.phi"]).result["plant.phi"][1:]
    assert np.array_equal(back, ours)                 # headneck applies every binding
    assert np.abs(ours - default).max() > 1e-3        # the overrides matter
    return ours


@pytest.mark.parametrize("tool,module", [("libcosim", "libcosimpy"), ("ecos", "ecospy")])
def test_libcosim_and_ecos_apply_every_parameter_of_the_archive(archive, headneck_jacobi,
                                                                 tool, module):
    phi = _foreign(tool, archive, module)
    assert len(phi) == N_MS
    assert np.abs(phi - headneck_jacobi).max() < 1e-12


def _other_host(tool, archive, module):
    """(exit code, plant.phi every 1 ms or None, stderr) of tests/archive_hosts.py."""
    pytest.importorskip(module, reason=f"{module} is not installed")
    run = subprocess.run([sys.executable, str(ROOT / "tests" / "archive_hosts.py"), tool,
                          str(archive), str(N_MS)], capture_output=True, text=True, timeout=900)
    phi = (np.array(json.loads(run.stdout.strip().splitlines()[-1])) if run.returncode == 0
           else None)
    return run.returncode, phi, run.stderr


@pytest.mark.parametrize("tool,module", [("fmpy_loop", "fmpy"),
                                         ("container_start", "fmu_manipulation_toolbox")])
def test_an_fmpy_loop_and_the_container_given_the_bindings_run_the_archive(
        archive, headneck_jacobi, tool, module):
    code, phi, err = _other_host(tool, archive, module)
    assert code == 0, err[-2000:]
    assert len(phi) == N_MS and np.abs(phi - headneck_jacobi).max() < 1e-12


@pytest.mark.parametrize("tool,module", [("fmpy_ssp", "fmpy.ssp.simulation"),
                                         ("container", "fmu_manipulation_toolbox")])
def test_fmpy_ssp_and_the_container_from_the_ssp_ignore_the_parameter_bindings(
        archive, headneck_jacobi, tool, module):
    """What the archive's README says of them: they run the FMUs' start values."""
    code, phi, err = _other_host(tool, archive, module)
    assert code == 0, err[-2000:]
    default = runner.run("step", stop=N_MS / 1000, algorithm="jacobi", record=["plant.phi"],
                         stimuli_via="fmu").result["plant.phi"][1:]
    assert np.abs(phi - headneck_jacobi).max() > 1e-2          # not the archive's run ...
    assert np.abs(phi - default).max() < 1e-3                  # ... the start values' one


def test_fmpy_ssp_refuses_a_passive_archive(fmus, tmp_path):
    """The passive neck holds u_ext by a binding, not a connection: fmpy.ssp 0.3.32 needs
    every input connector connected (the archive's README says so)."""
    archive = export("drop_damped", tmp_path / "passive.ssp")
    code, phi, err = _other_host("fmpy_ssp", archive, "fmpy.ssp.simulation")
    assert code == 4 and "UnboundLocalError" in err, err[-2000:]
    back = runner.run(str(archive), stop=0.05)                          # headneck runs it
    assert len(back.result["plant.phi"]) == 51


def test_a_system_without_connections_exports_schema_valid(fmus, tmp_path):
    root = _ssd(export("drop_damped", tmp_path / "d.ssp"))      # the plant alone
    validate_tree(root, "SystemStructureDescription.xsd")


# --- one archive = one run: variants, the files the scenario reads, the same metrics --------
def _scenario_copy(tmp_path):
    """validate_nbdl15.toml with the files it reads (data tables, the calibrated parameter
    file) in a folder of its own, so that the archive can be run after that folder is gone."""
    import shutil
    from orchestrator.experiments.scenario import HERE
    shutil.copy(HERE / "scenarios" / "validate_nbdl15.toml", tmp_path / "scenarios")
    for rel in ("data/t1_pulse.csv", "data/head_response.csv", "systems/calibrated.ssv"):
        shutil.copy(HERE / rel, tmp_path / rel)
    return tmp_path / "scenarios" / "validate_nbdl15.toml"


@pytest.mark.parametrize("label", ["calibrated-active", "calibrated-passive"])
def test_a_variant_archive_carries_its_files_and_gives_the_same_metric_values(fmus, tmp_path,
                                                                              label):
    import shutil
    src = tmp_path / "src"
    for sub in ("scenarios", "data", "systems"):
        (src / sub).mkdir(parents=True)
    archive = export(_scenario_copy(src), tmp_path / "v.ssp", variant=label)
    with zipfile.ZipFile(archive) as z:
        names = set(z.namelist())
        toml = z.read("resources/scenario.toml").decode()
    assert {"resources/data/head_response.csv", "resources/data/t1_pulse.csv"} <= names
    assert '"data/head_response.csv"' in toml and "../data" not in toml and "variants" not in toml
    shutil.rmtree(src)                  # nothing outside the archive is read from here on
    back = runner.run(str(archive))
    ref = runner.run("validate_nbdl15", variant=label)
    assert [(n, v) for n, v, *_ in back.metrics] == [(n, v) for n, v, *_ in ref.metrics]
    assert len(back.metrics) == 17
    assert back.result.data.dtype.names == ref.result.data.dtype.names
    for name in ref.result.data.dtype.names:
        assert np.array_equal(back.result[name], ref.result[name]), name
    if label.endswith("passive"):       # the plant alone: no controller or observer
        with zipfile.ZipFile(archive) as z:
            assert not {"resources/SMCController.fmu", "resources/NeckObserver.fmu"} & names


def _cli(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=900)


def _report_lines(stdout):
    """The metric and verdict lines of `headneck run` (not the file and timing lines)."""
    return [line for line in stdout.splitlines() if line.startswith("  ")]


@pytest.mark.parametrize("scenario,label", [("step", None), ("fig3_4_gain", "K = 2000")])
def test_headneck_run_of_the_archive_prints_what_the_scenario_run_prints(fmus, tmp_path,
                                                                        scenario, label):
    variant = ["--variant", label] if label else []
    exp = _cli("export", scenario, *variant, "--out", "a.ssp", cwd=tmp_path)
    assert exp.returncode == 0, exp.stderr
    if scenario == "fig3_4_gain":
        assert "(variant 'K = 2000')" in exp.stdout
    archive = _cli("run", "a.ssp", "--out", "oa", cwd=tmp_path)
    direct = _cli("run", scenario, *variant, "--out", "od", cwd=tmp_path)
    assert archive.returncode == direct.returncode == 0, archive.stderr + direct.stderr
    lines = _report_lines(direct.stdout)
    assert _report_lines(archive.stdout) == lines
    assert len(lines) >= 3
    if label:                           # the variant's claim verdict is printed by both
        assert any(line.startswith("  thesis: ") for line in lines)


def test_a_family_without_variant_exports_its_base_and_says_so(fmus, tmp_path):
    out = _cli("export", "fig3_4_gain", "--out", "base.ssp", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "fig3_4_gain is a family; exporting its base run" in out.stderr
    assert '"K = 2000"' in out.stderr and '"K = 8000"' in out.stderr
    with zipfile.ZipFile(tmp_path / "base.ssp") as z:
        assert "base run of the scenario family fig3_4_gain" in z.read("README.txt").decode()
    bad = _cli("export", "fig3_4_gain", "--variant", "K = 1", "--out", "x.ssp", cwd=tmp_path)
    assert bad.returncode == 1 and "Traceback" not in bad.stderr
    assert "no variant 'K = 1'" in bad.stderr and "'K = 2000'" in bad.stderr
    assert not (tmp_path / "x.ssp").exists()


def test_the_archive_scenario_is_the_concrete_variant():
    from orchestrator.export import archive_scenario, to_toml
    from orchestrator.tomlreader import tomllib
    path = ROOT / "orchestrator" / "scenarios" / "fig3_4_gain.toml"
    d, files = archive_scenario(path, "K = 2000")
    assert tomllib.loads(to_toml(d)) == d and files == {}
    assert "variants" not in d and "parameters" not in d
    scn = load(str(path)).variant("K = 2000")
    assert [m.get("options", {}) for m in d["metrics"]] == [m["options"] for m in scn.metrics]
    # claims comparing runs (trend, other scenarios, other variants) are not the archive's
    assert d["claims"] and all(set(c) <= {"text", "metric", "op", "value"} for c in d["claims"])
    passive, files = archive_scenario(ROOT / "orchestrator/scenarios/validate_nbdl15.toml",
                                      "thesis-passive")
    assert "controller.phi_ref" not in passive["stimuli"]          # dropped by the variant
    assert passive["record"] == load("validate_nbdl15").variant("thesis-passive").record
    assert sorted(files) == ["resources/data/head_response.csv", "resources/data/t1_pulse.csv"]


def test_runner_takes_a_variant_and_refuses_one_for_an_archive(fmus, archive):
    with pytest.raises(ValueError, match=r"no variant 'nope'.*'K = 2000'"):
        runner.run("fig3_4_gain", variant="nope")
    with pytest.raises(ValueError, match=r"an archive holds one run"):
        runner.run(str(archive), variant="K = 2000")
