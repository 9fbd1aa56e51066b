"""Export a scenario as a self-contained SSP archive (``headneck export``) (opened by :func:`orchestrator.cosim.archives.open_archive`).

The archive holds ``SystemStructure.ssd`` (components, connections with
units, the scenario's parameter values as ParameterBindings typed like the
FMU variables, the default experiment, the master annotation),
``resources/*.fmu`` (the FMUs it uses, a Stimuli FMU carrying the
scenario's time signals), ``resources/scenario.toml`` (the one run it holds:
stop time, recorded signals, metrics and claims for headneck),
``resources/data/*`` (every file that scenario reads: stimulus tables,
validation references) and ``README.txt``.

One archive is one run: a family's variant is exported as that concrete run
(its system, parameters, stimuli, records and metric options), the base when
no variant is named.
"""
import contextlib
import copy
import json
import math
import os
from pathlib import Path
import tempfile
import zipfile

from fmpy import read_model_description

from orchestrator.cosim.components import FMI3_TYPES
from orchestrator.cosim.master import (ConfigurationError, SimulationError, check_initialisation,
                                       fmi_source)
from orchestrator.errors import HeadneckError
from orchestrator.experiments.scenario import load, parameters_by_component
from orchestrator.cosim.ssp import PARAMETER_SET, fmu_units, write_ssd
from orchestrator.cosim.stimuli import build_stimuli_fmu, with_stimuli_component
from orchestrator.tomlreader import tomllib

README = """{title}: {description}

An SSP 1.0 archive exported by headneck: the {plant}neuromuscular head-neck model
as FMI {fmi} co-simulation FMUs built with {builder}.
{family}
Contents
  SystemStructure.ssd      components ({components}), connections, the parameter
                           values of this run
  resources/*.fmu          the FMUs; "stimuli" carries the run's time signals
  resources/scenario.toml  stop time ({stop} s), step ({step} s), recorded signals,
                           metrics and claims (read by headneck)
{data}
Parameter values sit in one inline ParameterSet per component, every one named
"{parameter_set}"; Real values are ssv:Real, every Real connector carries the unit its
FMU declares (defined under ssd:Units) and every connection joins equal units;
ssd:DefaultExperiment states start and stop.

Run it
  * headneck:  headneck run this.ssp            (Gauss-Seidel in the order stated in the
               org.headneck.master annotation; --algorithm jacobi for the parallel master)
               prints the metric values and claim verdicts of the run it was exported from.
  * libcosim:  CosimExecution.from_ssp_file("this.ssp", step_size=50_000)   # 0.05 ms in ns
  * ecos:      sim = EcosSimulation(ssp_path="this.ssp", step_size=5e-5)
               sim.init(parameter_set="{parameter_set}")   # ecos applies only a named set
  * any SSP 1.0 importer with FMI 2.0 co-simulation support, fixed step 5e-5 s, that
    applies ParameterBindings, String parameters included.
{hosts}
What a host needs
{platforms}
  * A Python host (fmpy, libcosimpy, ecospy, the container run by fmpy) needs nothing
    more.  A C/C++ executable (a cosim or ecos command line, your own C master) must
    preload the interpreter's shared library:
      LD_PRELOAD=<python libdir>/libpython3.X.so.1.0
    (libdir: python3 -c "import sysconfig; print(sysconfig.get_config_var('LIBDIR'))").
"""

# As measured on this archive's kind (step with two overrides, validate_nbdl15
# calibrated-active and calibrated-passive, 0.3 s each; README.md "Using the FMUs elsewhere";
# tests/test_export_roundtrip.py runs each importer).  Restate when an importer or the FMUs change.
HOSTS = """
Importers, as measured (plant.phi against headneck's Jacobi run of the archive, 0.3 s)
  * headneck run this.ssp: the trajectory, metric values and verdicts of the run it was
    exported from (headneck run SCENARIO [--variant LABEL]).
  * libcosim (pip install libcosimpy 0.0.6): every binding applied; within 1e-14 rad.
  * ecos (pip install ecospy 0.7.2; Debian's libtbb12): with
    sim.init(parameter_set="{parameter_set}"); identical.
  * fmpy loops (FMU2Slave per component, your own Jacobi loop over the SSD's
    connections, the SSD's bindings set in initialisation mode, String values included):
    identical.
  * fmu-manipulation-toolbox 2.0 container (fmucontainer -container this.ssp:5e-05):
    its SSD reader skips ssv: elements, so the container runs the FMUs' start values,
    not this run's parameters, and it exposes only connected outputs (-auto-local), none
    of a passive neck's plant.  Made from the JSON description it dumps (-dump-json) with
    the bindings added as "start" values and plant.phi as an "output", it is identical.
  * fmpy.ssp 0.3.32 (fmpy.ssp.simulation.simulate_ssp): ignores ParameterBindings (it
    runs start values), has no String parameters (its set_value raises "Unsupported
    type: String"), and needs every input connector connected: a passive archive, whose
    plant input u_ext is held by a binding, fails with UnboundLocalError ('start_p').
"""


PLATFORMS = {"linux64": "Linux x86-64", "win64": "64-bit Windows", "darwin64": "macOS x86-64",
             "linux32": "32-bit Linux", "win32": "32-bit Windows"}


def platforms(system):
    """The FMI platforms (binaries/<platform>/ folders) that every FMU of ``system``
    carries, read from the FMU files: a host runs the archive only on one of these."""
    common = None
    for comp in system.components.values():
        with zipfile.ZipFile(comp.source) as z:
            found = {n.split("/")[1] for n in z.namelist()
                     if n.startswith("binaries/") and n.count("/") >= 2 and not n.endswith("/")}
        common = found if common is None else common & found
    return sorted(common or ())


def platform_text(names, builder):
    """The README's first host need: the platforms ``names`` (see :func:`platforms`)."""
    import textwrap
    hosts = (" or ".join(PLATFORMS.get(n, n) for n in names) + " (the FMUs carry "
             + ", ".join(f"binaries/{n}" for n in names) + "; the importers above were "
             "measured on Linux x86-64)") if names else \
        "A platform the FMUs have binaries for (they share no binaries/ folder)"
    return textwrap.fill(f"{hosts} and CPython 3 (the {builder} binaries run the "
                         "Python slaves inside the importing process, on the standard library "
                         "alone; numba, if importable, compiles the physics kernels, and "
                         "HEADNECK_PURE=1 keeps the plain-Python path).", width=88,
                         initial_indent="  * ", subsequent_indent="    ")


README3_HOSTS = """
This archive's components are FMI 3.0 (pythonfmu3 {pythonfmu3}), described by SSP 1.0: its
schema and connector types (ssc:Real for a Float64, ssc:Integer for an Int32) are those of
an FMI 2.0 system; the archive of the same run with FMI 2.0 components is
headneck export ... --fmi 2 (the default).
{measured}
What a host needs
  * Linux x86-64 and CPython 3, as for the FMI 2.0 archives (the FMUs also carry
    pythonfmu3's x86_64-windows binary, not tried by headneck).  A C/C++ executable must
    preload the interpreter's shared library:
      LD_PRELOAD=<python libdir>/libpython3.X.so.1.0
  * pythonfmu3 ignores the start and stop time given to fmi3EnterInitializationMode: the
    Stimuli FMU learns the start time from the first doStep (outputs before it are the
    table's at t = 0); every FMU writes lastSuccessfulTime and terminateSimulation, never
    eventHandlingNeeded or earlyReturn (start them false); no event mode, no early return.
"""

# As measured on the step scenario's FMI 3.0 archive with two overrides (observer.K2 = 320,
# controller.lam = 12), 0.3 s (tests/test_fmi3.py runs each importer; docs/fmi3.md).
# Restate when an importer or the FMUs change.
HOSTS3 = """
Importers, as measured (plant.phi against headneck's Jacobi run of the archive, 0.3 s)
  * headneck run this.ssp: runs it with FMI 3.0 (the version of its FMUs): the trajectory,
    metric values and verdicts of the FMI 2.0 archive of the same run, bit for bit.
  * ecos (pip install ecospy 0.7.2; Debian's libtbb12): with
    sim.init(parameter_set="{parameter_set}"); identical.
  * fmpy loops (FMU3Slave per component, a Jacobi loop over the SSD's connections, the
    bindings set in initialisation mode, String values included): identical.
  * fmu-manipulation-toolbox 2.0 container: as for the FMI 2.0 archives, made from the
    .ssp it skips the ssv: bindings (0.074 rad off on this run); made from the JSON
    description it dumps with the bindings as "start" values and plant.phi as an output,
    identical, with an FMI 2.0 container interface (its default) or an FMI 3.0 one
    (fmucontainer -fmi 3).
  * libcosim (libcosimpy 0.0.6) refuses it: "Unsupported feature: Unsupported FMI version
    for FMU '.../resources/Stimuli.fmu'" (it has no FMI 3.0 support).
  * fmpy.ssp 0.3.32 refuses it: it runs FMI 1.0/2.0 components only ("Cannot find shared
    library .../binaries/linux64/NeckPlant.so").
"""


def _readme3(scn, base, variant, system, data, pythonfmu3):
    """README.txt of an archive with FMI 3.0 components: the FMI 2.0 text where it holds,
    its own importers and host notes."""
    text = _readme_text(scn, base, variant, system, data, "3.0", f"pythonfmu3 {pythonfmu3}")
    head, _, rest = text.partition("\nRun it\n")
    run = ("\nRun it\n"
           "  * headneck:  headneck run this.ssp            (Gauss-Seidel in the order stated in the\n"
           "               org.headneck.master annotation; --algorithm jacobi for the parallel master)\n"
           "               prints the metric values and claim verdicts of the run it was exported from.\n"
           "  * ecos:      sim = EcosSimulation(ssp_path=\"this.ssp\", step_size=5e-5)\n"
           f"               sim.init(parameter_set=\"{PARAMETER_SET}\")   # ecos applies only a named set\n"
           "  * any SSP 1.0 importer with FMI 3.0 co-simulation support, fixed step 5e-5 s, that\n"
           "    applies ParameterBindings, String parameters included.\n")
    return head + run + README3_HOSTS.format(
        pythonfmu3=pythonfmu3, measured=HOSTS3.format(parameter_set=PARAMETER_SET))


def readme(scn, base, variant, system, data, fmi=2):
    """README.txt of the archive of ``scn`` (variant ``variant`` of ``base``, or the base),
    its components FMI ``fmi`` (2 or 3)."""
    if fmi == 3:
        from orchestrator.build import _pythonfmu3_version
        return _readme3(scn, base, variant, system, data, _pythonfmu3_version())
    import pythonfmu
    return _readme_text(scn, base, variant, system, data, "2.0",
                        f"pythonfmu {pythonfmu.__version__}")


PLANT_KINDS = {"NeckPlant": "one-pivot", "HeadNeckPlant": "two-pivot"}   # FMU -> the model


def _plant_kind(system):
    """"one-pivot", "two-pivot" or, for a system of other FMUs, "" (from the FMUs' names)."""
    kinds = {PLANT_KINDS[Path(c.source).stem] for c in system.components.values()
             if Path(c.source).stem in PLANT_KINDS}
    return " and ".join(sorted(kinds))


def _readme_text(scn, base, variant, system, data, fmi, builder):
    """The README of an archive whose FMUs are FMI ``fmi`` ("2.0", "3.0") built by
    ``builder`` ("pythonfmu 0.7.0")."""
    labels = [v["label"] for v in base.variants]
    if variant is not None:
        family = (f"\nThis is variant {variant!r} of the scenario family {base.name} "
                  f"(variants: {', '.join(labels)}); each variant is its own archive\n"
                  f"(headneck export {base.name} --variant LABEL).\n")
    elif labels:
        family = (f"\nThis is the base run of the scenario family {base.name}; its variants "
                  f"({', '.join(labels)})\nare exported one per archive with "
                  f"headneck export {base.name} --variant LABEL.\n")
    else:
        family = ""
    listed = (f"  resources/{DATA_DIR}/          the files the run reads (stimulus tables, validation\n"
              f"                           references): {', '.join(Path(e).name for e in data)}\n"
              if data else "")
    return README.format(title=scn.name, description=scn.description, family=family,
                         plant=f"{_plant_kind(system)} ".lstrip(), fmi=fmi, builder=builder,
                         components=", ".join(system.components),
                         stop=scn.stop, step=scn.step, data=listed, parameter_set=PARAMETER_SET,
                         hosts=HOSTS.format(parameter_set=PARAMETER_SET),
                         platforms=platform_text(platforms(system), builder))


def coerce(value, typ, where):
    """``value`` as the Python type of FMI type ``typ``; ValueError naming ``where``."""
    if typ == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} = {value!r}: expected a number (the variable is Real)")
        return float(value)
    if typ == "Integer":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise ValueError(f"{where} = {value!r}: expected a whole number (the variable is Integer)")
        return int(value)
    if typ == "Boolean":
        if value in (True, False, 0, 1, "true", "false"):
            return value in (True, 1, "true")
        raise ValueError(f"{where} = {value!r}: expected true/false or 1/0 (the variable is Boolean)")
    return str(value)


# --- the archive's scenario.toml: the one concrete run, its files inside the archive ---------
DATA_DIR = "data"        # under resources/, beside scenario.toml
# claim keys that need another run (another variant or scenario): not decided by one archive
_OTHER_RUNS = ("other", "other_variant", "trend", "compare_variants", "within")
_SINGLE_RUN_OPS = ("<", ">", "<=", ">=")


def _toml_key(key):
    """A TOML key: bare where TOML allows it, quoted otherwise ("plant.phi")."""
    key = str(key)
    return key if key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key) \
        else json.dumps(key)


def _toml_value(value):
    """``value`` as a TOML value (inline tables and arrays; floats by repr, exact)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if value != value else
                                                          ("inf" if value > 0 else "-inf"))
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)    # a JSON string is a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}"
                                for k, v in value.items()) + " }"
    raise TypeError(f"{value!r} ({type(value).__name__}) has no TOML form")


def to_toml(d, header=""):
    """A scenario dict as TOML text: scalars first, then tables of tables ([name."key"])
    and arrays of tables ([[name]]), the nested values inline."""
    lines = [f"# {line}" for line in header.splitlines()]
    tables = {k: v for k, v in d.items() if isinstance(v, dict)}
    arrays = {k: v for k, v in d.items()
              if isinstance(v, list) and v and all(isinstance(e, dict) for e in v)}
    for key, value in d.items():
        if key not in tables and key not in arrays:
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    for key, table in tables.items():
        lines += ["", f"[{_toml_key(key)}]"] + [f"{_toml_key(k)} = {_toml_value(v)}"
                                     for k, v in table.items()]
    for key, items in arrays.items():
        for item in items:
            lines += ["", f"[[{_toml_key(key)}]]"] + [f"{_toml_key(k)} = {_toml_value(v)}"
                                                       for k, v in item.items()]
    return "\n".join(lines) + "\n"


def _claim_for(claim, label):
    """The claim as the archive of variant ``label`` (None: the base) states it, or None if
    one run cannot decide it (it compares runs, or belongs to another variant)."""
    if set(_OTHER_RUNS) & set(claim) or claim.get("op") not in _SINGLE_RUN_OPS or "value" not in claim:
        return None
    if "variant" in claim and claim["variant"] != label:
        return None
    return {k: v for k, v in claim.items() if k != "variant"}


def archive_scenario(scn_path, label=None):
    """(scenario dict, {archive entry: source file}) of the one run an archive of
    ``scn_path`` holds: variant ``label`` (None: the base) resolved as
    :meth:`Scenario.variant` resolves it, every file it reads (csv stimuli, metric
    references) given a place under ``resources/data/`` and its path rewritten to it.

    Parameter values are not in it: the SSD's bindings carry them (a variant's
    parameter file included).
    """
    scn_path = Path(scn_path)
    with open(scn_path, "rb") as f:
        d = tomllib.load(f)
    v = next((v for v in d.get("variants", []) if v["label"] == label), None) if label else {}
    if v is None:
        raise HeadneckError(f"{scn_path}: no variant {label!r}; variants: "
                            f"{[v['label'] for v in d.get('variants', [])]}")
    files = {}          # resolved source -> archive entry

    def carried(relative, what):
        source = (scn_path.parent / relative).resolve()
        if not source.is_file():
            raise HeadneckError(f"{scn_path}: {what}: {relative!r} is not a file ({source})")
        if source not in files:
            name, n = source.name, 1
            while f"resources/{DATA_DIR}/{name}" in files.values():    # two files, one name
                n += 1
                name = f"{source.stem}_{n}{source.suffix}"
            files[source] = f"resources/{DATA_DIR}/{name}"
        return files[source][len("resources/"):]

    out = {k: d[k] for k in ("description", "figure", "stop", "step", "algorithm",
                             "record_interval", "plot", "end_when") if k in d}
    out["system"] = "../SystemStructure.ssd"
    for key in ("record", "limits"):
        if key in v or key in d:
            out[key] = v.get(key, d.get(key))
    stimuli = dict(d.get("stimuli", {}), **v.get("stimuli", {}))
    for target in v.get("drop_stimuli", []):
        stimuli.pop(target, None)
    for target, spec in stimuli.items():
        if "csv" in spec:
            csv = dict(spec["csv"])
            csv["file"] = carried(csv["file"], f"stimulus {target}")
            spec = {"csv": csv}
        stimuli[target] = spec
    if stimuli:
        out["stimuli"] = stimuli
    metrics = []
    for m in d.get("metrics", []):
        m = dict(m, options=dict(m.get("options", {}), **v.get("options", {})))
        if "reference" in m["options"]:
            m["options"]["reference"] = carried(m["options"]["reference"],
                                                f"metric {m.get('name', m['kind'])} reference")
        if not m["options"]:
            del m["options"]
        metrics.append(m)
    if metrics:
        out["metrics"] = metrics
    claims = [c for c in (_claim_for(c, label) for c in d.get("claims", [])) if c is not None]
    if claims:
        out["claims"] = claims
    return out, {entry: source for source, entry in files.items()}


TEMPORARY = "in the temporary folder: set TMPDIR to a disk with room"
_DISK_FULL = ("[Errno 28]", "[Errno 27]", "[Errno 122]")   # ENOSPC, EFBIG, EDQUOT


PARTIAL = ".headneck_export_"      # the folder beside ``out`` of the archive being written


@contextlib.contextmanager
def _writing(place, what):
    """An OSError within (a full disk, a read-only folder) as a HeadneckError naming
    ``place``, ``what`` was written and the file the error names (not the partial archive
    or ``place`` itself: zipfile's errors name no file, a partial's name would puzzle).
    pythonfmu builds in a child process, whose OSError arrives as a RuntimeError's text."""
    try:
        yield
        return
    except OSError as err:
        name = err.filename
        shown = name and PARTIAL not in str(name) and Path(name) != Path(place)
        file = f" (writing {name})" if shown else ""
        why = err.strerror or str(err)
    except RuntimeError as err:
        full = next((e for e in _DISK_FULL if e in str(err)), None)
        if full is None:
            raise
        file, why = "", str(err).rsplit(full, 1)[1].strip().splitlines()[0]
    raise HeadneckError(f"{place}: cannot write {what}: {why}{file}; nothing written")


def export(scenario, out, overrides=None, variant=None, fmi=2):
    """Write the SSP archive of ``scenario`` (name or path), or of its variant labelled
    ``variant``, to ``out`` (replaced if it exists); returns its path.  ``fmi``: 2, or 3
    for the FMI 3.0 builds (fmus/fmi3/, a Stimuli FMU built as FMI 3.0) in the same SSP
    1.0 system description (docs/fmi3.md).

    Before anything is written the FMUs are instantiated with the archive's
    parameter values and run their own initialisation checks once, so a value
    an FMU refuses fails here (ValueError naming the component and the FMU's
    message) and not when the archive is run.
    """
    base = load(scenario)
    scn = base.variant(variant) if variant is not None else base
    if scn.system.startswith("analytic:"):
        raise HeadneckError(f"scenario {scn.name}: its system {scn.system!r} is a formula, "
                            "not FMUs; there is nothing to export")
    system = copy.deepcopy(scn.load_system())
    if fmi not in (2, 3):
        raise ValueError(f"fmi = {fmi!r}: expected 2 or 3")
    for comp in system.components.values():
        comp.source = fmi_source(comp.source, fmi)
    out = Path(out)
    params = dict(scn.parameters)
    params.update(overrides or {})
    toml, data = archive_scenario(scn.path, variant)
    toml_text = to_toml(toml, header=f"{scn.name}: the run this archive holds (exported by "
                        "headneck from\n" f"{scn.path.name}); parameter values are in "
                        "SystemStructure.ssd.")
    if tomllib.loads(toml_text) != toml:          # the writer above is this module's own
        raise RuntimeError(f"{scn.name}: scenario.toml does not read back as written")
    with tempfile.TemporaryDirectory(prefix="headneck_export_") as tmp:
        tmp = Path(tmp)
        if scn.stimuli:
            with _writing(tmp, f"the archive's Stimuli FMU ({TEMPORARY})"):
                fmu = build_stimuli_fmu(scn, tmp / "stimuli", system, fmi=fmi)
            system = with_stimuli_component(system, scn, fmu)
        for comp, values in parameters_by_component(params).items():
            if comp not in system.components:
                raise ValueError(f"parameter {comp}.{next(iter(values))}: no component {comp!r} "
                                 f"in system {system.name} (components: {list(system.components)})")
            system.components[comp].parameters.update(values)
        sources, units, unit_defs = {}, {}, {}
        for name, comp in system.components.items():
            if not comp.source.exists():
                raise ValueError(f"{comp.source} does not exist: run `headneck build` first")
            md = read_model_description(str(comp.source), validate=False)
            # FMI 3.0 types by their SSP 1.0 names (ssc:Real for a Float64, ...)
            kinds = {v.name: (v.causality, FMI3_TYPES.get(v.type, v.type))
                     for v in md.modelVariables}
            for pname, value in comp.parameters.items():
                if pname not in kinds:
                    raise ValueError(f"parameter {name}.{pname}: {comp.source.name} has no such variable")
                comp.connectors.setdefault(pname, kinds[pname])
                comp.parameters[pname] = coerce(value, kinds[pname][1], f"parameter {name}.{pname}")
            units[name], defs = fmu_units(comp.source)
            for unit, base_unit in defs.items():
                if unit_defs.setdefault(unit, base_unit) != base_unit:
                    raise ValueError(f"unit {unit!r}: {comp.source.name} defines it as {base_unit}, "
                                     f"another FMU as {unit_defs[unit]}")
            sources[name] = f"resources/{comp.source.name}"
        try:
            check_initialisation(system, stop=scn.stop, step=scn.step, fmi=fmi)
        except (ConfigurationError, SimulationError) as err:
            why = err.reason if isinstance(err, SimulationError) else err
            raise ValueError(f"{scn.name}: the FMUs refuse these parameters ({why}); "
                             "nothing written") from None
        with _writing(tmp, f"the archive's SystemStructure.ssd and README.txt ({TEMPORARY})"):
            write_ssd(system, tmp / "SystemStructure.ssd", sources, units=units,
                      unit_definitions=unit_defs, experiment=(0.0, scn.stop))
            (tmp / "README.txt").write_text(readme(scn, base, variant, system, data, fmi))
        # written into a temporary folder beside ``out`` and renamed when complete: a
        # failed write (a full disk) leaves neither a partial archive nor a changed ``out``
        with _writing(out, "the archive"), \
                tempfile.TemporaryDirectory(prefix=PARTIAL, dir=out.parent) as part:
            partial = Path(part) / out.name
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
                z.write(tmp / "SystemStructure.ssd", "SystemStructure.ssd")
                z.write(tmp / "README.txt", "README.txt")
                z.writestr("resources/scenario.toml", toml_text)
                for entry, source in data.items():
                    z.write(source, entry)
                for name, comp in system.components.items():
                    arc = sources[name]
                    if arc not in z.namelist():
                        z.write(comp.source, arc)
            os.replace(partial, out)
    return out
