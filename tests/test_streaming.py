"""Bounded memory, results.csv streamed row by row, the sidecar results.json."""
import hashlib
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
import tracemalloc
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from orchestrator.experiments import runner
from orchestrator.cosim.master import SimulationError, simulate
from orchestrator.cosim.output import headneck_version
from orchestrator.experiments.scenario import SYSTEM_DIR, load
from orchestrator.cosim.ssp import read_ssd

ROOT = Path(__file__).resolve().parents[1]


def _read_csv(path):
    """(header, rows as float arrays); asserts that every line is complete."""
    text = Path(path).read_text()
    assert text.endswith("\n"), "the last row is cut off"
    lines = text.splitlines()
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    assert all(len(r) == len(header) for r in rows)
    return header, np.array([[float(x) for x in r] for r in rows]).reshape(-1, len(header))


def test_a_sigkilled_run_leaves_a_csv_with_every_row_recorded(fmus, tmp_path):
    """--stop 1e7 starts at once (2e11 steps: nothing is allocated per step), streams
    rows as it records them, and a SIGKILL mid-way leaves a CSV that parses."""
    out = tmp_path / "run"
    csv = out / "results.csv"
    # TMPDIR: the SIGKILL leaves the run's FMU resource folders (no exit handler runs) here
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", "step", "--stop",
                             "1e7", "--mode", "inprocess", "--out", str(out)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    seen = 0
    try:
        deadline = time.monotonic() + 120
        while seen < 150 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            seen = csv.read_text().count("\n") - 1 if csv.exists() else 0
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert seen >= 150, proc.stderr.read().decode()[-2000:]
    assert proc.returncode == -signal.SIGKILL
    header, rows = _read_csv(csv)
    assert len(rows) >= seen
    assert header == ["time"] + load("step").record
    # every row in order, 1 ms apart, and holding the values the run computed
    assert np.allclose(np.diff(rows[:, 0]), 1e-3, rtol=0, atol=1e-12)
    ref = runner.run("step", stop=0.1, mode="inprocess").result
    for j, name in enumerate(header):
        assert np.array_equal(rows[:101, j], ref[name]), name
    assert json.loads((out / "results.json").read_text())["settings"]["stop"] == 1e7


def _peak_of_2000_steps(stop):
    """Peak traced allocation [bytes] of a run stopped (KeyboardInterrupt) after
    2000 steps, ``stop`` setting only how long the run would have been."""
    def interrupt(n, total, elapsed):
        raise KeyboardInterrupt
    scn = load("impact_nbdl15")          # three stimuli from a 322-row table
    targets, table = scn.stimulus_table()
    system = scn.load_system()
    tracemalloc.start()
    try:
        with pytest.raises(SimulationError, match="interrupted") as err:
            simulate(system, stop, mode="inprocess", progress=interrupt,
                     stimuli={t: (table, i) for i, t in enumerate(targets)})
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(err.value.result.data) == 101         # rows of 0..0.1 s, then the interrupt
    return peak


def test_memory_does_not_depend_on_the_number_of_steps(fmus):
    """Structural: a run planned for 2e6 steps allocates no more than one planned for
    2e4 when both stop after the same 2000 steps.  A list of step times alone would
    add 2e6 x 32 bytes = 64 MB."""
    small, large = _peak_of_2000_steps(1.0), _peak_of_2000_steps(100.0)
    assert large - small < 256_000, (small, large)


def _fmu_units(path):
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return {sv.get("name"): (sv[0].get("unit") or "", sv.get("description") or "")
            for sv in root.iter("ScalarVariable")}


def test_sidecar_describes_columns_settings_version_and_fmus(fmus, tmp_path):
    outcome = runner.run("step", stop=0.02, overrides={"observer.K2": 320.0},
                         algorithm="jacobi", out=tmp_path)
    header, rows = _read_csv(tmp_path / "results.csv")
    assert np.array_equal(rows, outcome.result.data.view((float, len(header))))   # bit for bit
    side = json.loads((tmp_path / "results.json").read_text())
    assert list(side["columns"]) == header
    system = read_ssd(SYSTEM_DIR / "closed_loop.ssd")
    for name in header[1:]:
        comp, _, var = name.partition(".")
        unit, desc = _fmu_units(system.components[comp].source)[var]
        assert side["columns"][name] == {"unit": unit, "description": desc}, name
    assert side["columns"]["plant.phi"]["unit"] == "rad"
    s = side["settings"]
    assert (s["system"], s["algorithm"], s["step"], s["mode"], s["stop"]) == (
        "closed_loop", "jacobi", 5e-5, "fmi", 0.02)
    assert s["parameters"]["observer"]["K2"] == 320.0
    assert side["headneck"] == headneck_version() and side["headneck"]
    assert side["scenario"] == "step"
    assert set(side["fmus"]) == set(system.components)
    for comp, info in side["fmus"].items():
        assert info["sha256"] == hashlib.sha256(Path(info["path"]).read_bytes()).hexdigest()


def test_a_crossed_limit_shows_plain_numbers_and_the_csv_keeps_the_crossing_row(fmus, tmp_path):
    scn = tmp_path / "lim.toml"
    text = Path(load("step").path).read_text()
    assert 'limits = { "plant.phi" = [-3.0, 3.0] }' in text
    scn.write_text(text.replace('[-3.0, 3.0]', '[-0.1, 0.1]'))
    with pytest.raises(SimulationError) as err:
        runner.run(str(scn), stop=1.0, out=tmp_path / "o")
    msg = str(err.value)
    assert "np." not in msg and "float64" not in msg
    v = float(msg.split("plant.phi = ")[1].split()[0])
    assert v > 0.1 and "outside the limits [-0.1, 0.1]" in msg
    header, rows = _read_csv(tmp_path / "o" / "results.csv")
    assert len(rows) == len(err.value.result.data)
    assert rows[-1, header.index("plant.phi")] == v
