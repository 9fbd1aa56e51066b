"""Shared fixtures: the built FMUs and a small fmpy stepping helper; the suite's own TMPDIR."""
import os
from pathlib import Path
import shutil
import tempfile

import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from orchestrator import build
from orchestrator.cosim.components import STATUS, fmi_callbacks, unzipped


_SESSION_TMP = []


@pytest.hookimpl(trylast=True)         # after pytest's tmp_path plugin has its factory
def pytest_configure(config):
    """Every temporary folder of the suite, its subprocesses' included, goes into one folder
    removed at the end: fmpy extracts each FMU it is given into a folder of its own, and the
    processes the tests kill (SIGKILL, os._exit) cannot remove theirs (about a thousand
    folders a run otherwise stayed in /tmp).  Tests that check what a run leaves behind
    give it a TMPDIR of its own, as before.  pytest's own tmp_path folders stay where pytest
    keeps them (its last three runs), fixed before TMPDIR changes."""
    factory = getattr(config, "_tmp_path_factory", None)
    if factory is not None:
        factory.getbasetemp()
    folder = tempfile.mkdtemp(prefix="headneck-tests-")
    _SESSION_TMP.append((folder, os.environ.get("TMPDIR")))
    os.environ["TMPDIR"] = folder
    tempfile.tempdir = None             # tempfile reads TMPDIR again


def pytest_unconfigure(config):
    folder, before = _SESSION_TMP.pop()
    if before is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = before
    tempfile.tempdir = None
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="session")
def fmus():
    """Build every FMU (idempotent) and return {name: path}.  One build at a time: the
    suite's workers (pytest-xdist) share fmus/, and the first builds while the others wait."""
    build.FMU_DIR.mkdir(parents=True, exist_ok=True)
    with open(build.FMU_DIR / ".build.lock", "w") as lock:
        try:
            import fcntl
            fcntl.flock(lock, fcntl.LOCK_EX)
        except ImportError:             # not POSIX: one worker (-n 0) is the safe choice
            pass
        paths = build.build_all(log=lambda *a: None)
    return {p.stem: p for p in paths}


class Stepper:
    """One FMU instance through fmpy: set parameters, then step with inputs."""

    def __init__(self, path, params=None, inputs0=None, start=0.0):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.unzip = unzipped(path)
        self.messages = []        # (status name, text), see orchestrator.cosim.components
        self._cb = fmi_callbacks(self.messages)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=Path(path).stem)
        self.fmu.instantiate(callbacks=self._cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=start)
        self.fmu.enterInitializationMode()
        self.set(params or {})
        self.set(inputs0 or {})
        self.status = None
        self.t = start

    def set(self, values):
        for name, value in values.items():
            typ = self.types[name]
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                      "String": self.fmu.setString, "Boolean": self.fmu.setBoolean}[typ]
            setter([self.vr[name]], [value])

    def init(self):
        self.fmu.exitInitializationMode()
        return self

    def get(self, *names):
        vals = self.fmu.getReal([self.vr[n] for n in names])
        return vals[0] if len(names) == 1 else vals

    def step(self, h, inputs=None):
        """One doStep from self.t; returns the raw fmi2Status (0 = OK)."""
        if inputs:
            self.set(inputs)
        f = self.fmu._functions["fmi2DoStep"]
        status = f(self.fmu.component, self.t, h, 1)
        if status <= 1:
            self.t += h
        return status

    def errors(self):
        return " | ".join(m for s, m in self.messages if s in STATUS[2:])

    def close(self):
        # after fmi2Fatal only fmi2FreeInstance is allowed (pythonfmu crashes on terminate)
        if not any(st == "Fatal" for st, _ in self.messages):
            self.fmu.terminate()
        # not fmpy's freeInstance(): it also dlcloses the pythonfmu library while the
        # interpreter still holds objects it created (a later segfault)
        self.fmu.fmi2FreeInstance(self.fmu.component)


@pytest.fixture
def stepper():
    made = []

    def make(path, params=None, inputs0=None):
        s = Stepper(path, params, inputs0)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()
