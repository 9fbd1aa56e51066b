"""Bad input on the command line, row by row (issue "Hardening"): each row runs
``headneck`` in a subprocess and checks the exit code (1 bad input, 2 bad usage),
a fragment of the one-line message, that no traceback is shown, and that no
``headneck_*`` temporary folder is left behind (each run gets its own TMPDIR)."""
import os
from pathlib import Path
import shutil
import struct
import subprocess
import sys
import zipfile

import pytest

ROOT = Path(__file__).resolve().parents[1]
SSD = ROOT / "orchestrator" / "systems" / "closed_loop.ssd"

SCENARIO = """description = "CSV stimulus"
system = "closed_loop"
stop = 0.01
record = ["plant.phi"]

[stimuli."plant.T_ext"]
csv = {{ file = "{csv}", column = "T" }}
"""

# (id, argv ({d} = the fixture folder), exit code, fragments of stderr)
ROWS = [
    ("stop-inf", "run step --stop inf", 2, ["--stop", "'inf'", "finite time > 0"]),
    ("stop-nan", "run step --stop nan", 2, ["--stop", "'nan'"]),
    ("stop-negative", "run step --stop -1", 2, ["--stop", "'-1'"]),
    ("step-zero", "run step --step 0", 2, ["--step", "'0'"]),
    ("run-out-file", "run step --out {d}/afile", 1, ["--out", "afile", "not a folder"]),
    ("run-out-proc", "run step --out /proc/x", 1, ["--out /proc/x", "cannot be written"]),
    ("report-out-file", "report --out {d}/afile", 1, ["--out", "not a folder"]),
    ("report-out-proc", "report --out /proc/x", 1, ["--out /proc/x", "cannot be written"]),
    ("report-processes", "report --processes -1", 2, ["--processes", "'-1'", ">= 1"]),
    ("export-out-proc", "export step --out /proc/x.ssp", 1, ["/proc/x.ssp", "cannot be written"]),
    ("export-out-folder", "export step --out {d}/folder.ssp", 1, ["folder.ssp", "is a folder"]),
    ("export-out-suffix", "export step --out {d}/afile", 1, ["afile", "ending in .ssp"]),
    ("bench-stop", "bench --stop 0", 2, ["--stop", "'0'"]),
    ("bench-repeats", "bench --repeats 0", 2, ["--repeats", "'0'", ">= 1"]),
    ("set-form", "run step --set foo", 2, ["--set 'foo'", "NAME=VALUE"]),
    ("ssp-deflate", "run {d}/deflate.ssp", 1, ["deflate.ssp", "'SystemStructure.ssd' is damaged"]),
    ("ssp-crc", "run {d}/crc.ssp", 1, ["crc.ssp", "'SystemStructure.ssd' is damaged", "CRC"]),
    ("ssp-dotdot", "run {d}/dotdot.ssp", 1, ["dotdot.ssp", "'../../x'", "refused"]),
    ("ssp-absolute", "run {d}/absolute.ssp", 1, ["absolute.ssp", "'/abs/x'", "absolute path"]),
    ("ssp-missing", "run {d}/missing.ssp", 1, ["missing.ssp", "no such file"]),
    ("fmu-dotdot", "run step --stop 0.01 --out {d}/o --swap controller={d}/dotdot.fmu", 1,
     ["dotdot.fmu", "'../../x'", "refused"]),
    ("fmu-damaged", "run step --stop 0.01 --out {d}/o --swap controller={d}/damaged.fmu", 1,
     ["damaged.fmu", "is damaged"]),
    ("fmu-damaged-inprocess", "run step --stop 0.01 --out {d}/o --mode inprocess "
     "--swap controller={d}/damaged.fmu", 1, ["damaged.fmu", "is damaged"]),
    ("csv-short-row", "run {d}/short.toml", 1, ["short.csv, line 3", "short row", "column 2"]),
    ("csv-missing", "run {d}/missing.toml", 1, ["nothere.csv", "No such file"]),
    ("csv-not-a-number", "run {d}/nan.toml", 1, ["word.csv, line 3, column 2 ('T')", "'abc'"]),
    ("csv-binary", "run {d}/binary.toml", 1, ["binary.csv", "not a text CSV file"]),
    ("toml-stop-type", "run {d}/stop_abc.toml", 1,
     ["stop_abc.toml", "stop = 'abc' (a string)", "expected a finite number > 0"]),
    ("toml-record-type", "run {d}/record_type.toml", 1,
     ["record_type.toml", "record = 'plant.phi' (a string)", "list of strings"]),
    ("no-scenario", "run nope", 1, ["no scenario 'nope'", "known scenarios"]),
    ("no-variant", "run fig3_4_gain --variant nope", 1, ["no variant 'nope'", "K = 2000"]),
    ("list-variants", "list", 0, []),
]


def _flip(zip_path, member, at, out):
    """A copy of ``zip_path`` with 4 bytes of ``member``'s data overwritten (at="start"
    of a deflated member: an invalid block type; "middle" of a stored one: a bad CRC)."""
    data = bytearray(zip_path.read_bytes())
    with zipfile.ZipFile(zip_path) as z:
        info = z.getinfo(member)
    n, e = struct.unpack("<HH", data[info.header_offset + 26:info.header_offset + 30])
    start = info.header_offset + 30 + n + e
    pos = start if at == "start" else start + info.compress_size // 2
    for k in range(4):
        data[pos + k] = 0xFF if at == "start" else data[pos + k] ^ 0xFF
    out.write_bytes(data)


@pytest.fixture(scope="module")
def inputs(fmus, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_inputs")
    (d / "afile").write_text("not a folder\n")
    (d / "folder.ssp").mkdir()
    good, stored = d / "good.ssp", d / "stored.ssp"
    for path, method in ((good, zipfile.ZIP_DEFLATED), (stored, zipfile.ZIP_STORED)):
        with zipfile.ZipFile(path, "w", method) as z:
            z.write(SSD, "SystemStructure.ssd")
    _flip(good, "SystemStructure.ssd", "start", d / "deflate.ssp")
    _flip(stored, "SystemStructure.ssd", "middle", d / "crc.ssp")
    shutil.copy(good, d / "dotdot.ssp")
    with zipfile.ZipFile(d / "dotdot.ssp", "a") as z:
        z.writestr("../../x", "outside")
    with zipfile.ZipFile(d / "absolute.ssp", "w") as z:
        z.writestr("/abs/x", "outside")
    _flip(fmus["SMCController"], "modelDescription.xml", "start", d / "damaged.fmu")
    shutil.copy(fmus["SMCController"], d / "dotdot.fmu")
    with zipfile.ZipFile(d / "dotdot.fmu", "a") as z:
        z.writestr("../../x", "outside")
    csvs = {"short": "time,T\n0,0\n0.005\n", "word": "time,T\n0,0\n0.005,abc\n"}
    for name, text in csvs.items():
        (d / f"{name}.csv").write_text(text)
    (d / "binary.csv").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe" * 8)
    for toml, csv in (("short", "short.csv"), ("missing", "nothere.csv"), ("nan", "word.csv"),
                      ("binary", "binary.csv")):
        (d / f"{toml}.toml").write_text(SCENARIO.format(csv=csv))
    base = SCENARIO.format(csv="short.csv").split("\n[stimuli")[0]
    (d / "stop_abc.toml").write_text(base.replace("stop = 0.01", 'stop = "abc"'))
    (d / "record_type.toml").write_text(base.replace('record = ["plant.phi"]',
                                                     'record = "plant.phi"'))
    return d


def headneck(args, cwd, tmp):
    """Run the CLI in a subprocess with its own TMPDIR; returns the CompletedProcess."""
    env = dict(os.environ, TMPDIR=str(tmp),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("argv,code,fragments", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_bad_input_row(inputs, tmp_path, argv, code, fragments):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = headneck(argv.format(d=inputs).split(), inputs, tmp)
    assert out.returncode == code, out.stderr
    assert "Traceback" not in out.stderr, out.stderr
    for fragment in fragments:
        assert fragment in out.stderr, out.stderr
    if code:
        assert len(out.stderr.strip().splitlines()[-1]) > 20        # a message, not a bare code
    assert not list(tmp.glob("headneck_*")), "temporary folders left behind"


def test_list_shows_variant_labels(inputs, tmp_path):
    out = headneck(["list"], inputs, tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("fig3_4_gain "))
    assert '--variant "K = 2000" | "K = 3000"' in lines[k + 1]


def test_debug_shows_the_traceback(inputs, tmp_path):
    out = headneck(["--debug", "run", "step", "--set", "foo"], inputs, tmp_path)
    assert out.returncode == 2 and "Traceback" in out.stderr and "NAME=VALUE" in out.stderr
    out = headneck(["run", "step", "--stop", "0.01", "--out", str(tmp_path / "o"),
                    "--set", "plant.nope=1", "--debug"], inputs, tmp_path)
    assert out.returncode == 1 and "Traceback" in out.stderr and "'nope'" in out.stderr


def test_unexpected_errors_say_internal_error():
    from orchestrator.cli import _message
    from orchestrator.errors import HeadneckError
    code, text = _message(ZeroDivisionError("division by zero"))
    assert code == 3 and "internal error: ZeroDivisionError" in text and "--debug" in text
    assert _message(HeadneckError("bad"))[0] == 1
    assert _message(FileNotFoundError(2, "No such file or directory", "x.csv")) == \
        (1, "x.csv: No such file or directory")


def test_export_replaces_an_existing_archive(inputs, tmp_path):
    target = tmp_path / "step.ssp"
    target.write_bytes(b"old")
    out = headneck(["export", "step", "--out", str(target)], inputs, tmp_path)
    assert out.returncode == 0, out.stderr
    with zipfile.ZipFile(target) as z:
        assert "SystemStructure.ssd" in z.namelist()
    assert [p.name for p in tmp_path.iterdir() if p.name != "step.ssp"] == []   # no leftovers
    help_text = headneck(["export", "--help"], inputs, tmp_path).stdout
    assert "existing file is replaced" in " ".join(help_text.split())


def test_a_refused_run_leaves_no_folder_it_made_and_keeps_one_it_was_given(inputs, tmp_path):
    """A value refused at initialisation writes no file; the output folders the command made
    for it (nested ones included) go too, while a folder that existed before stays."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    made = tmp_path / "new" / "deeper"
    out = headneck(["run", "step", "--set", "plant.m_head=-5", "--out", str(made)], inputs, tmp)
    assert out.returncode == 1 and "m_head = -5.0" in out.stderr, out.stderr
    assert not (tmp_path / "new").exists()
    given = tmp_path / "given"
    given.mkdir()
    out = headneck(["run", "step", "--set", "plant.m_head=-5", "--out", str(given)], inputs, tmp)
    assert out.returncode == 1 and given.is_dir() and not any(given.iterdir())
    ok = headneck(["run", "step", "--stop", "0.01", "--out", str(made)], inputs, tmp)
    assert ok.returncode == 0 and (made / "results.csv").exists(), ok.stderr
