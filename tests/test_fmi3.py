"""The FMI 3.0 builds (issue #27): the same slaves as the FMI 2.0 FMUs, through pythonfmu3.

``headneck build`` makes every FMU twice from one source (orchestrator/build.py, the adapter
plant_src/fmi3_adapter.py).  Checked here: each of the seven FMI 3.0 FMUs validates in fmpy,
declares each variable as its FMI 2.0 twin does (type mapped, same causality, variability,
initial, unit, description, start), states its capabilities truthfully, and writes every
Float64 start so that it reads back as the slave's own double.
"""
import math
from pathlib import Path
import tempfile
import zipfile
from xml.etree import ElementTree as ET

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from orchestrator import build
from orchestrator.cosim.stimuli import build_stimuli_fmu
from orchestrator.experiments.scenario import load

TYPES = {"Real": "Float64", "Integer": "Int32", "String": "String", "Boolean": "Boolean"}


@pytest.fixture(scope="session")
def fmus3():
    """Build every FMU as FMI 3.0 (idempotent) and return {name: path}."""
    paths = build.build_all(log=lambda *a: None, versions=(3,))
    return {p.stem: p for p in paths}


@pytest.fixture(scope="session")
def stimuli_pair(tmp_path_factory):
    """The step scenario's Stimuli FMU as FMI 2.0 and as FMI 3.0."""
    scn = load("step")
    system = scn.load_system()
    root = tmp_path_factory.mktemp("stimuli")
    return {fmi: build_stimuli_fmu(scn, root / f"fmi{fmi}", system, fmi=fmi) for fmi in (2, 3)}


def _pairs(fmus, fmus3, stimuli_pair):
    out = [(name, fmus[name], fmus3[name]) for name in sorted(fmus)]
    return out + [("Stimuli", stimuli_pair[2], stimuli_pair[3])]


def test_seven_fmi3_fmus_validate_in_fmpy(fmus, fmus3, stimuli_pair):
    pairs = _pairs(fmus, fmus3, stimuli_pair)
    assert len(pairs) == 7 and sorted(fmus3) == sorted(fmus)
    for name, _, path3 in pairs:
        md = read_model_description(str(path3), validate=False)
        assert md.fmiVersion == "3.0" and md.coSimulation is not None, name
        assert md.coSimulation.modelIdentifier == name
        assert validate_fmu(str(path3)) == [], name


def test_fmi3_declares_every_variable_as_its_fmi2_twin(fmus, fmus3, stimuli_pair):
    for name, path2, path3 in _pairs(fmus, fmus3, stimuli_pair):
        v2 = {v.name: v for v in read_model_description(str(path2)).modelVariables}
        v3 = {v.name: v for v in read_model_description(str(path3)).modelVariables}
        # FMI 3.0 requires one independent variable: time, in s
        assert v3.pop("time").causality == "independent", name
        assert list(v3) == list(v2), name
        for n, a in v2.items():
            b = v3[n]
            assert (TYPES[a.type], a.causality, a.variability, a.initial, a.unit,
                    a.description) == (b.type, b.causality, b.variability, b.initial,
                                       b.unit, b.description), f"{name}.{n}"
            if a.type == "Real" and a.start is not None:
                # FMI 2.0 writes 16 significant digits, so equal to within one or two ulp
                assert math.isclose(float(a.start), float(b.start), rel_tol=4e-16,
                                    abs_tol=1e-300), f"{name}.{n}"
            else:
                assert a.start == b.start, f"{name}.{n}"


def _model_description(path):
    with zipfile.ZipFile(path) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def test_fmi3_capability_flags_are_stated_not_left_to_pythonfmu3(fmus3, stimuli_pair):
    # pythonfmu3 0.3.4's to_xml fills canHandleVariableCommunicationStepSize from the last
    # common option (canSerializeFMUState, false by default): docs/fmi3.md
    for path in list(fmus3.values()) + [stimuli_pair[3]]:
        cs = _model_description(path).find("CoSimulation")
        assert cs.get("canHandleVariableCommunicationStepSize") == "true", path
        assert cs.get("canGetAndSetFMUState") == "true", path
        assert cs.get("canSerializeFMUState") == "true", path
        assert cs.get("canBeInstantiatedOnlyOncePerProcess") == "false", path


def test_pythonfmu3_alone_misstates_variable_step_size(tmp_path):
    """The gap the build works around, measured on pythonfmu3 itself: built through its
    Python API with no options, a slave that can take any step is declared unable to."""
    from pythonfmu3.builder import FmuBuilder
    script = tmp_path / "Gap3.py"
    script.write_text(
        "from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64\n"
        "class Gap3(Fmi3Slave):\n"
        "    def __init__(self, **kw):\n"
        "        super().__init__(**kw)\n"
        "        self.time = 0.0\n"
        "        self.register_variable(Float64('time', causality=Fmi3Causality.independent,"
        " variability=Fmi3Variability.continuous))\n"
        "    def do_step(self, t, h):\n"
        "        return True\n")
    fmu = FmuBuilder.build_FMU(script, dest=tmp_path / "out")
    cs = _model_description(fmu).find("CoSimulation")
    # pythonfmu3's own default for this flag is True (FMI3_MODEL_OPTIONS_COSIM)
    assert cs.get("canHandleVariableCommunicationStepSize") == "false"


def test_fmi3_float64_starts_read_back_as_the_slaves_own_doubles(fmus3, stimuli_pair, tmp_path):
    """Every Float64 start in the modelDescription is the slave's value at build time,
    exactly (pythonfmu3 alone writes 16 significant digits: 14.005814250510406 became
    14.00581425051041)."""
    checked = 0
    for name, path in fmus3.items():
        src = build.find(name)
        cls = build.slave_class(src)
        resources = tempfile.mkdtemp(prefix=f"{name}_", dir=tmp_path)
        for r in src.resources:
            Path(resources, Path(r).name).write_bytes((build.ROOT / r).read_bytes())
        slave = cls(instance_name="x", resources=resources)
        for v in read_model_description(str(path)).modelVariables:
            if v.type == "Float64" and v.start is not None:
                assert float(v.start) == getattr(slave, v.name), f"{name}.{v.name}"
                checked += 1
    assert checked > 200


# --- runs: FMI 3.0 trajectories equal FMI 2.0 ones ---------------------------------------
# Every component: step = NeckPlant, DelayLine, NeckObserver, SMCController and (stimuli
# through an FMU) Stimuli; fig4_1a_delay = DelayLineAcc; the two-pivot variant =
# HeadNeckPlant.  Short runs: what differs between the standards is the FMI layer, which
# every step exercises.
SUBSET = [("step", "", 0.05, "fmu"), ("fig4_1a_delay", "", 0.05, "master"),
          ("validate_nbdl15", "two-pivot-active", 0.05, "fmu")]


def _every_output(scn):
    system = scn.load_system()
    return [f"{n}.{v.name}" for n, c in system.components.items()
            for v in read_model_description(str(c.source)).modelVariables
            if v.causality == "output"]


@pytest.mark.parametrize("path", ["compiled", "pure"])
@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("name, label, stop, via", SUBSET)
def test_fmi3_runs_equal_fmi2_bit_for_bit(fmus, fmus3, monkeypatch, name, label, stop, via,
                                          algorithm, path):
    from orchestrator.experiments import runner
    from plant_src import fmi_interface
    if path == "pure":
        monkeypatch.setenv(fmi_interface.PURE_ENV, "1")
    else:
        pytest.importorskip("numba", reason="the compiled path needs numba")
        monkeypatch.delenv(fmi_interface.PURE_ENV, raising=False)
    from orchestrator.cosim import fmi_loop
    loops = []
    for_plan = fmi_loop.for_plan
    monkeypatch.setattr(fmi_loop, "for_plan", lambda *a: loops.append(for_plan(*a)) or loops[-1])
    scn = load(name)
    scn = scn.variant(label) if label else scn
    kw = dict(stop=stop, algorithm=algorithm, stimuli_via=via, record=_every_output(scn))
    r2 = runner.run(scn, fmi=2, **kw).result
    r3 = runner.run(scn, fmi=3, **kw).result
    # both standards on the compiled fmi loop, or (pure path) both on the Python loop
    assert [loop is not None for loop in loops] == [path == "compiled"] * 2
    assert (r2.settings["fmi"], r3.settings["fmi"]) == ("2.0", "3.0")
    assert r3.settings["fmus"]["plant"]["path"].endswith(f"fmi3/{Path(r2.settings['fmus']['plant']['path']).name}")
    assert r2.names == r3.names and len(r2.names) > 20
    assert len(r2.data) == round(stop / 1e-3) + 1
    assert r2.data.tobytes() == r3.data.tobytes()


def _cli(*argv):
    import os
    import subprocess
    import sys
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(build.ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
    p = subprocess.run([sys.executable, "-m", "orchestrator.cli", *argv], capture_output=True,
                       text=True, cwd=build.ROOT, env=env, timeout=300)
    return p.returncode, p.stderr


def test_fmi3_inprocess_and_mixed_systems_are_refused_with_a_reason(fmus, fmus3, tmp_path):
    code, err = _cli("run", "step", "--fmi", "3", "--mode", "inprocess", "--stop", "0.01",
                     "--out", str(tmp_path / "a"))
    assert code == 1 and "Traceback" not in err
    assert "--fmi 3 with --mode inprocess" in err and "no FMI version" in err
    code, err = _cli("run", "step", "--fmi", "3", "--swap", f"plant={fmus['NeckPlant']}",
                     "--stop", "0.01", "--out", str(tmp_path / "b"))
    assert code == 1 and "Traceback" not in err
    assert "an FMI 2.0 FMU in a run of FMI 3.0 components" in err and "refuses a mix" in err
    assert not (tmp_path / "b" / "results.csv").exists()


# --- a C host through the FMI 3.0 C API -------------------------------------------------
@pytest.mark.parametrize("path", ["compiled", "pure"])
def test_a_c_host_runs_an_fmi3_fmu_with_libpython_preloaded_and_exits_cleanly(
        stepper, fmus, fmus3, tmp_path, path):
    """tests/c_host/host3.c: pythonfmu3's library does not link libpython (as pythonfmu's);
    preloaded, the C host's trajectory is the FMI 2.0 FMU's, and it exits cleanly (the
    exit guard: docs/fmi3.md)."""
    import os
    import shutil
    import subprocess
    import sysconfig

    import fmpy
    import host_exit_probe
    gcc = shutil.which("gcc")
    libpython = Path(sysconfig.get_config_var("LIBDIR") or "") / (sysconfig.get_config_var("INSTSONAME") or "")
    if gcc is None or not libpython.is_file():
        pytest.skip("needs gcc and a shared libpython")
    host = tmp_path / "host3"
    subprocess.run([gcc, "-O1", f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(host),
                    str(Path(__file__).parent / "c_host" / "host3.c"), "-ldl"], check=True)
    folder = tmp_path / "NeckPlant3"
    with zipfile.ZipFile(fmus3["NeckPlant"]) as z:
        z.extractall(folder)
    md = read_model_description(str(fmus3["NeckPlant"]))
    vr = next(v.valueReference for v in md.modelVariables if v.name == "phi")
    args = [str(host), str(folder), "NeckPlant", md.guid, str(vr), "200", "0.001"]
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "HEADNECK_PURE")}
    env["PYTHONPATH"] = os.pathsep.join([str(build.ROOT)] + sys_path_extra())
    if path == "pure":
        env["HEADNECK_PURE"] = "1"
    bare = subprocess.run(args, capture_output=True, text=True, env=env)
    assert bare.returncode != 0 and "undefined symbol" in bare.stderr
    run = subprocess.run(args, capture_output=True, text=True,
                         env=dict(env, LD_PRELOAD=str(libpython)))
    assert run.returncode == 0, run.stderr
    assert not any(w in run.stderr for w in host_exit_probe.ALLOCATOR_WORDS), run.stderr
    assert ("compiled by numba" in run.stderr) == (path == "compiled" and _has_numba()), run.stderr
    s = stepper(fmus["NeckPlant"]).init()
    ours = []
    for _ in range(200):
        s.step(0.001)
        ours.append(s.get("phi"))
    assert [float(x) for x in run.stdout.split()] == ours


def _has_numba():
    import importlib.util
    return importlib.util.find_spec("numba") is not None


def sys_path_extra():
    import os
    return [os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []


# --- what the FMI 2.0 FMUs guarantee, checked for the FMI 3.0 builds ---------------------
class Stepper3:
    """One FMI 3.0 FMU instance through fmpy (conftest.Stepper's twin)."""

    def __init__(self, path, params=None, inputs0=None, start=0.0):
        import ctypes
        from fmpy.fmi3 import FMU3Slave
        from orchestrator.cosim.components import STATUS, unzipped
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.messages = []
        self._log = lambda env, status, cat, msg: self.messages.append(
            (STATUS[status], msg.decode("utf-8", "replace")))
        self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=unzipped(path),
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=Path(path).stem)
        self.fmu.instantiate(loggingOn=True, logMessage=self._log)
        self.fmu.enterInitializationMode(startTime=start)
        self.set(params or {})
        self.set(inputs0 or {})
        self.t = start
        # sentinels: what fmi3DoStep writes is seen, what it leaves keeps these
        self.flags = [ctypes.c_bool(True), ctypes.c_bool(True), ctypes.c_bool(True),
                      ctypes.c_double(-1.0)]

    def set(self, values):
        for name, value in values.items():
            setter = {"Float64": self.fmu.setFloat64, "Int32": self.fmu.setInt32,
                      "String": self.fmu.setString, "Boolean": self.fmu.setBoolean}[self.types[name]]
            setter([self.vr[name]], [value])

    def init(self):
        self.fmu.exitInitializationMode()
        return self

    def get(self, *names):
        vals = self.fmu.getFloat64([self.vr[n] for n in names])
        return vals[0] if len(names) == 1 else vals

    def step(self, h, inputs=None):
        import ctypes
        if inputs:
            self.set(inputs)
        f = self.fmu._functions["fmi3DoStep"]
        status = f(self.fmu.component, self.t, h, True, *map(ctypes.byref, self.flags))
        if status <= 1:
            self.t += h
        return status

    def errors(self):
        return " | ".join(m for s, m in self.messages if s in ("Discard", "Error", "Fatal"))

    def close(self):
        if not any(st == "Fatal" for st, _ in self.messages):
            self.fmu.terminate()
        self.fmu.fmi3FreeInstance(self.fmu.component)


@pytest.fixture
def stepper3():
    made = []

    def make(*args, **kwargs):
        s = Stepper3(*args, **kwargs)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


STATE_CASES = [
    ("NeckPlant", {}, lambda t: {"u_flex": 0.5 if t < 0.08 else 0.0, "u_ext": 0.1}),
    ("HeadNeckPlant", {}, lambda t: {"u_flex": 0.5 if t < 0.08 else 0.0, "u_ext": 0.1}),
    ("DelayLine", {"method": "transport"}, lambda t: {"u1": math.sin(40 * t), "u2": t}),
    ("DelayLine", {"method": "pade", "order": 3}, lambda t: {"u1": math.sin(40 * t), "u2": t}),
    ("DelayLineAcc", {}, lambda t: {"u1": math.sin(40 * t), "u2": t}),
    ("NeckObserver", {"phi_hat0": 0.1}, lambda t: {"phi_meas": 0.3 * t, "phi_dot_meas": 0.3,
                                                   "u_flex": 0.2}),
    ("SMCController", {}, lambda t: {"phi": 0.1 * t, "phi_dot": 0.1, "phi_ref": 0.5}),
    ("Stimuli", {}, lambda t: {}),
]


@pytest.mark.parametrize("name,params,inputs", STATE_CASES)
def test_fmi3_fmu_state_get_set_and_serialize_restore_everything(stepper3, fmus3, stimuli_pair,
                                                                   name, params, inputs):
    """As tests/test_interop.py's FMI 2.0 state test: the outputs after a restore (of the
    state, and of its serialised bytes) repeat the first pass bit for bit, time too."""
    import numpy as np
    path = stimuli_pair[3] if name == "Stimuli" else fmus3[name]
    s = stepper3(path, params, inputs(0.0)).init()
    outs = [v.name for v in s.md.modelVariables if v.causality in ("output", "independent")]
    h, n1, n2 = 5e-5, 1000, 1600

    def advance(k0, k1):
        rows = []
        for k in range(k0, k1):
            assert s.step(h, inputs(k * h)) == 0, s.errors()
            rows.append(s.get(*outs))
        return np.array(rows)

    advance(0, n1)
    state = s.fmu.getFMUState()
    blob = s.fmu.serializeFMUState(state)
    t1 = s.t
    first = advance(n1, n2)
    s.fmu.setFMUState(state)
    s.t = t1
    again = advance(n1, n2)
    s.fmu.setFMUState(s.fmu.deserializeFMUState(blob))
    s.t = t1
    from_blob = advance(n1, n2)
    s.fmu.freeFMUState(state)
    assert np.array_equal(first, again) and np.array_equal(first, from_blob)
    assert first[0, outs.index("time")] == t1 + h       # time restored with the state
    if name != "Stimuli":
        assert np.ptp(first, axis=0).max() > 0          # the outputs moved after the save


def test_fmi3_do_step_writes_last_successful_time_and_terminate_not_the_other_flags(
        stepper3, fmus3):
    """pythonfmu3 0.3.4's fmi3DoStep writes lastSuccessfulTime, and terminateSimulation only
    for a step result that has one (the adapter's results do: false); eventHandlingNeeded and
    earlyReturn it never writes: a host must start them false (docs/fmi3.md)."""
    s = stepper3(fmus3["SMCController"]).init()
    assert s.step(1e-3) == 0
    event, terminate, early, reached = (f.value for f in s.flags)
    assert reached == 1e-3
    assert terminate is False
    assert (event, early) == (True, True)       # the sentinels, never written
    s.flags[1].value = True
    assert s.step(1e-3, {"phi": float("inf")}) == 2             # refused: fmi3Discard ...
    assert s.flags[1].value is False                            # ... not the end of the run


def test_fmi3_start_time_reaches_the_slaves_at_the_first_step(stepper3, tmp_path):
    """pythonfmu3's fmi3EnterInitializationMode drops startTime; the adapter passes the first
    step's communication point to the slave (Stimuli snaps to start + n h from it).  Only
    the outputs before the first step are the table's at t = 0 (docs/fmi3.md)."""
    from controller_src.stimuli_source import CSV_NAME, Table, write_csv
    csv = tmp_path / CSV_NAME
    write_csv(csv, ["ramp"], Table([0.0, 1.0], [[0.0, 1.0]]))
    fmu2 = build.build_one(build.STIMULI, tmp_path / "s2", resources=[csv], log=lambda *a: None)
    fmu3 = build.build_one(build.STIMULI, tmp_path / "s3", resources=[csv], log=lambda *a: None,
                           fmi=3)
    from conftest import Stepper
    s2 = Stepper(fmu2, start=0.5).init()
    s3 = stepper3(fmu3, start=0.5).init()
    try:
        assert s2.get("ramp") == 0.5 and s3.get("ramp") == 0.0  # the gap, before any step
        # start + n h (what Stimuli snaps to when it knows the start) differs in the last
        # bit from the host's accumulated t + h from n = 3 on: without the start, it differs
        h = 0.03
        for _ in range(8):
            assert s2.step(h) == 0 and s3.step(h) == 0
            assert s3.get("ramp") == s2.get("ramp")
        assert s3.get("time") == s3.t
    finally:
        s2.close()


def test_bad_parameters_and_inputs_are_refused_not_a_crash_in_fmi3(fmus3, stepper3):
    """A slave never raises into pythonfmu3 (which would answer fmi3Fatal): a bad parameter
    refuses the initialisation, a non-finite input the step, each with its reason."""
    from orchestrator.cosim.master import SimulationError
    from orchestrator.experiments import runner
    with pytest.raises(SimulationError, match=r"Fmax_flex = -1\.0: expected a finite value > 0"):
        runner.run("step", stop=0.01, fmi=3, overrides={"plant.Fmax_flex": -1.0})
    s = stepper3(fmus3["SMCController"]).init()
    assert s.step(1e-3, {"phi": float("nan")}) == 2             # fmi3Discard, logged why
    assert "input phi = nan is not finite; step refused" in s.errors()
    assert s.step(1e-3, {"phi": 0.1}) == 0                      # the instance lives on


def test_fmi3_instances_are_reset_and_reused_like_fmi2_ones(fmus3):
    """As tests/test_instance_reuse.py: a reused (fmi3Reset) instance starts like a new one,
    and no run instantiates anew (pythonfmu3 prepends the resources folder to sys.path at
    each fmi3InstantiateCoSimulation, as pythonfmu does)."""
    import sys

    import numpy as np

    from orchestrator.cosim import components
    from orchestrator.experiments import runner
    kw = dict(stop=0.05, fmi=3, record=["plant.phi", "observer.phi_hat", "controller.u"])
    first = runner.run("step", **kw).result
    path_len = len(sys.path)
    changed = runner.run("step", overrides={"observer.K2": 320.0, "plant.m_head": 5.5}, **kw).result
    again = runner.run("step", **kw).result
    assert not np.array_equal(changed.data, first.data)
    assert again.data.tobytes() == first.data.tobytes()
    assert len(sys.path) == path_len
    a = components.Fmi3Component("x", fmus3["DelayLine"])
    b = components.Fmi3Component("x", fmus3["DelayLine"])
    assert a.fmu.component != b.fmu.component
    a.close()
    b.close()
    pool = components._POOL[(components.unzipped(fmus3["DelayLine"]), "x", 3)]
    assert len(pool) == 2


ENDER = '''
from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64
from pythonfmu3.fmi3slave import Fmi3StepResult


class Ender3(Fmi3Slave):
    """Counts time; asks the host to end the run from t = 0.01 s on."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.time = 0.0
        self.y = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("y", causality=Fmi3Causality.output,
                                       variability=Fmi3Variability.continuous))

    def do_step(self, t, h):
        self.y = t + h
        return Fmi3StepResult(terminateSimulation=t + h >= 0.01 - 1e-12)
'''


@pytest.mark.parametrize("path", ["compiled", "pure"])
def test_an_fmi3_terminate_request_ends_the_run_where_it_was_made(tmp_path, monkeypatch, path):
    """fmi3DoStep's terminateSimulation (a foreign FMU's; headneck's never ask) stops the
    run at that step with the reason, in the compiled fmi loop and in the Python loop."""
    from pythonfmu3.builder import FmuBuilder

    from orchestrator.cosim import components
    from orchestrator.cosim.master import SimulationError, simulate
    from orchestrator.cosim.ssp import Component, System
    from plant_src import fmi_interface
    if path == "pure":
        monkeypatch.setenv(fmi_interface.PURE_ENV, "1")
    else:
        monkeypatch.delenv(fmi_interface.PURE_ENV, raising=False)
    script = tmp_path / "Ender3.py"
    script.write_text(ENDER)
    fmu = FmuBuilder.build_FMU(script, dest=tmp_path / "out",
                               canHandleVariableCommunicationStepSize=True)
    system = System("ender", {"ender": Component("ender", fmu)}, [])
    try:
        with pytest.raises(SimulationError) as err:
            simulate(system, 0.1, step=1e-3, record=["ender.y"], record_interval=1e-3, fmi=3)
    finally:
        # this FMU has no exit guard of its own: give its library headneck's
        fmi_interface.guard_library_exit(str(Path(components.unzipped(fmu)) / "resources"))
    assert "asked to terminate the simulation" in err.value.reason
    assert err.value.reason.startswith("fmi3 status 3")
    assert abs(err.value.time - 0.009) < 1e-9          # the step from 0.009 s asked
    assert err.value.result["ender.y"][-1] == pytest.approx(0.009)


# --- export: an SSP 1.0 archive with FMI 3.0 components ---------------------------------
EXPORT_SETS = ["--set", "observer.K2=320", "--set", "controller.lam=12"]
N_MS = 300


@pytest.fixture(scope="module")
def archives(tmp_path_factory, fmus, fmus3):
    root = tmp_path_factory.mktemp("archives")
    out = {}
    for fmi in (2, 3):
        out[fmi] = root / f"step{fmi}.ssp"
        code, err = _cli("export", "step", "--fmi", str(fmi), *EXPORT_SETS, "--out", str(out[fmi]))
        assert code == 0, err
    return out


def test_an_fmi3_archive_holds_fmi3_components_and_runs_back_as_its_fmi2_twin(archives):
    import numpy as np

    from orchestrator.experiments import runner
    with zipfile.ZipFile(archives[3]) as z:
        fmus_in = [n for n in z.namelist() if n.endswith(".fmu")]
        assert len(fmus_in) == 5                     # the four of closed_loop + Stimuli
        for n in fmus_in:
            assert ET.fromstring(zipfile.ZipFile(z.open(n)).read("modelDescription.xml")).get(
                "fmiVersion") == "3.0", n
        readme = z.read("README.txt").decode()
    assert "FMI 3.0 co-simulation FMUs built with pythonfmu3" in readme
    assert "libcosim (libcosimpy 0.0.6) refuses it" in readme
    kw = dict(stop=0.2, record=["plant.phi", "controller.u", "observer.phi_hat"])
    r2 = runner.run(str(archives[2]), **kw).result
    r3 = runner.run(str(archives[3]), **kw).result
    assert (r2.settings["fmi"], r3.settings["fmi"]) == ("2.0", "3.0")   # each its own
    assert r2.data.tobytes() == r3.data.tobytes()
    assert np.ptp(r3["plant.phi"]) > 0.05


def _host(script, tool, archive, *extra):
    import json
    import subprocess
    import sys

    import numpy as np
    run = subprocess.run([sys.executable, str(build.ROOT / "tests" / script), tool, str(archive),
                          str(N_MS), *extra], capture_output=True, text=True, timeout=900)
    if run.returncode == 3:
        pytest.skip(f"{tool} is not importable here: {run.stderr.strip()[-200:]}")
    phi = (np.array(json.loads(run.stdout.strip().splitlines()[-1])) if run.returncode == 0
           else None)
    return run.returncode, phi, run.stderr


@pytest.fixture(scope="module")
def jacobi3(archives):
    from orchestrator.experiments import runner
    return runner.run(str(archives[3]), stop=N_MS / 1000, algorithm="jacobi",
                      record=["plant.phi"]).result["plant.phi"][1:]


@pytest.mark.parametrize("script,tool,extra", [
    ("foreign_hosts.py", "ecos", ("headneck",)),
    ("archive_hosts.py", "fmpy_loop", ()),
    ("archive_hosts.py", "container3_start", ())])
def test_other_hosts_run_the_fmi3_archive_as_headneck_does(archives, jacobi3, script, tool,
                                                           extra):
    code, phi, err = _host(script, tool, archives[3], *extra)
    assert code == 0, err[-1500:]
    assert len(phi) == N_MS
    assert abs(phi - jacobi3).max() < 1e-9


def test_libcosim_and_fmpy_ssp_refuse_the_fmi3_archive_and_say_why(archives):
    import subprocess
    import sys
    pytest.importorskip("libcosimpy")
    code = ("import sys\n"
            "from libcosimpy.CosimExecution import CosimExecution\n"
            "from libcosimpy._internal import get_last_error_message\n"
            "try:\n"
            "    CosimExecution.from_ssp_file(sys.argv[1], step_size=50_000)\n"
            "except AssertionError:\n"
            "    print(get_last_error_message())\n")
    out = subprocess.run([sys.executable, "-c", code, str(archives[3])], capture_output=True,
                         text=True, timeout=300)
    assert "Unsupported FMI version" in out.stdout, out.stdout + out.stderr[-500:]
    code, phi, err = _host("archive_hosts.py", "fmpy_ssp", archives[3])
    assert code == 4 and "binaries/linux64" in err
