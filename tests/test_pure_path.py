"""numba is a declared dependency of headneck (not something objective-rating-metrics happens
to pull in), and the pure path keeps working without it: a fresh interpreter in which
``import numba`` fails, and one with ``HEADNECK_PURE=1``, run validate_nbdl15 with its ISO
18571 metrics (the closed loop, the FMU kernels and the DTW all as plain Python) to the same
trajectory and the same metric values as the compiled path, bit for bit."""
import json
import os
from pathlib import Path
import re
import subprocess
import sys

from orchestrator.tomlreader import tomllib

ROOT = Path(__file__).resolve().parents[1]

# A fresh interpreter; with "block", `import numba` fails in it, as on a host without numba.
_RUN = """
import hashlib, json, sys
if sys.argv[1] == "block":
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name == "numba" or name.startswith("numba."):
                raise ImportError("numba blocked for this test")
    sys.meta_path.insert(0, Block())
from orchestrator.experiments import runner
out = {}
for mode in ("inprocess", "fmi"):
    r = runner.run("validate_nbdl15", variant="calibrated-active", stop=float(sys.argv[2]),
                   mode=mode)
    out[mode] = {"hash": hashlib.sha256(r.result.data.tobytes()).hexdigest(),
                 "loop": r.result.settings.get("loop"),
                 "metrics": {m[0]: m[1] for m in r.metrics}}
out["numba_loaded"] = "numba" in sys.modules
print(json.dumps(out))
"""
STOP = 1.31          # s: covers the ISO windows (data time 0-0.3 s, time offset 1 s)


def _python(numba, stop, pure=False):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("HEADNECK_PURE", None)
    if pure:
        env["HEADNECK_PURE"] = "1"
    out = subprocess.run([sys.executable, "-c", _RUN, numba, str(stop)], capture_output=True,
                         text=True, env=env, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_numba_is_a_declared_dependency():
    with open(ROOT / "pyproject.toml", "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    assert any(re.match(r"numba\s*([<>=!~;\[]|$)", d) for d in deps), deps


def test_without_numba_and_with_headneck_pure_the_run_and_its_metrics_are_the_same(fmus):
    compiled = _python("free", STOP)
    blocked = _python("block", STOP)
    pure = _python("free", STOP, pure=True)
    assert compiled["numba_loaded"] and compiled["inprocess"]["loop"] == "compiled"
    assert not blocked["numba_loaded"] and not pure["numba_loaded"]
    for got in (blocked, pure):
        assert got["inprocess"]["loop"].startswith("python")
        for mode in ("inprocess", "fmi"):
            assert got[mode]["hash"] == compiled[mode]["hash"], mode
            assert got[mode]["metrics"] == compiled[mode]["metrics"], mode
    iso = compiled["inprocess"]["metrics"]["iso_rotation"]
    assert 0.5 < iso <= 1.0                 # the ratings ran: the comparison can fail
