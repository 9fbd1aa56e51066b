"""Scenarios: declarative TOML files that say what to run and what to report.

A scenario file (``orchestrator/scenarios/NAME.toml``)::

    description = "one line for `headneck list`"
    system = "closed_loop"              # orchestrator/systems/<system>.ssd, or a path
    stop = 1.0                          # s
    step = 5e-5                         # s (optional)
    algorithm = "gauss-seidel"          # optional, else the system's
    record = ["plant.phi", ...]         # recorded signals: outputs or inputs, checked
                                        # against the FMUs' modelDescriptions before the
                                        # run (orchestrator.experiments.recording); `headneck
                                        # run --record C.V` adds to it
    record_interval = 1e-3              # s (optional; 5e-5, every step, for CFC filtering)
    plot = ["angle", "input", "activation"]   # panels of the figure (optional)
    limits = { "plant.phi" = [-3.0, 3.0] }    # outside: the run failed (divergence)
    end_when = { "plant.phi" = [-0.3, 0.3] }  # outside: the run is complete (e.g. strength)

    [parameters]                        # on top of the system's bindings
    "controller.K" = 6000.0

    [stimuli."controller.phi_ref"]      # one per stimulated input
    step = { time = 0.0, value = 0.5 }

    [[metrics]]
    name = "rise_time"
    kind = "rise"                       # see orchestrator.experiments.metrics.KINDS
    signal = "plant.phi"
    options = { target = 0.5 }
    thesis = "150-300 ms for fast volunteer movements"   # optional, for the report

    [[variants]]                        # a family: each variant changes the base run
    label = "K = 2000"
    parameter_file = "../systems/x.ssv" # optional, under the variant's parameters (see
                                        # file_parameters: one file for active and passive)
    parameters = { "controller.K" = 2000.0 }
    stimuli = { "controller.phi_ref" = { step = { time = 0.0, value = 0.3 } } }
    options = { target = 0.3 }          # merged into every metric's options

    [[claims]]                          # the thesis' statements, checked by the report
    text = "no overshoot"
    metric = "overshoot"                # of this scenario (base or each variant)
    op = "<"                            # <, >, <=, >=
    value = 1.0                         # or: other = "scenario" (same metric there),
                                        # or: trend = "increasing" | "decreasing" over variants

Stimulus forms (all become one piecewise-linear Table): ``constant =
{value}``, ``step = {time, value, before = 0}``, ``pulse = {start, duration,
amplitude}``, ``half_sine = {start, duration, amplitude, points = 200}``,
``ramp = {start, rate, until}``, ``table = {times = [...], values = [...]}``,
``csv = {file, time = "time", column, scale = 1, offset = 0, time_offset = 0}``
(file relative to the scenario file; the column's value times ``scale`` plus
``offset``).

``time_offset`` [s] shifts a measured table into model time: model time =
data time + time_offset, e.g. 1.0 lets the active neck settle for 1 s before
a pulse that starts at data time 0.  It must be the same value on every csv
stimulus of a scenario (base and variants; an absent key counts as 0), so the
scenario has one data time base (``Scenario.time_offset``, used by the
validation metrics); a variant cannot shift it.  Load refuses a mixture.

``derivative = 1 | 2`` turns a csv column into its first or second time
derivative (per second, e.g. T1 pitch rate and acceleration from the pitch
angle), computed when the scenario loads from the table it names:
Savitzky-Golay (:mod:`orchestrator.experiments.smoothing`, equal to
``scipy.signal.savgol_filter`` to 1e-9 and the same floats on every CPU: a least-squares polynomial of
order ``polyorder = 3`` over a sliding window of ``window = 0.021`` s, zero
phase, exact for polynomials up to that order) on the table's uniform time
grid.  It suits smooth film-type data such as the NBDL T1 pitch: the window
fixes the bandwidth in seconds, the same for every table, where a smoothing
spline would choose its own smoothing per table.

:func:`load` checks every key against :data:`SCHEMA` (and the ``[[metrics]]``,
``[[variants]]``, ``[[claims]]`` schemas, the stimulus forms' :data:`FORMS`) before
using it: an unknown key, a missing one or a value of the wrong type or range is a
HeadneckError naming the file, the key and what was expected.
"""
from dataclasses import dataclass, field, replace
import math
import os
from pathlib import Path
import re

import numpy as np

from controller_src.stimuli_source import StimuliError, Table, column, merge, read_rows
from orchestrator.experiments import metrics as _metrics
from orchestrator.errors import LISTED, HeadneckError, listing, shown
from orchestrator.tomlreader import tomllib
from orchestrator.experiments.plotting import PANELS
from orchestrator.experiments.smoothing import savgol_derivative
from orchestrator.cosim.ssp import read_ssd

HERE = Path(__file__).resolve().parents[1]     # the package: scenarios/, systems/, data/
SCENARIO_DIR = HERE / "scenarios"
SYSTEM_DIR = HERE / "systems"


@dataclass
class Scenario:
    name: str
    description: str
    system: str
    stop: float
    step: float = 5e-5
    algorithm: str = None
    record: list = None
    record_interval: float = 1e-3
    parameters: dict = field(default_factory=dict)     # "comp.var" -> value
    stimuli: dict = field(default_factory=dict)        # "comp.var" -> Table (1 column)
    metrics: list = field(default_factory=list)
    plot: list = field(default_factory=lambda: ["angle", "input", "activation"])
    limits: dict = field(default_factory=dict)
    end_when: dict = field(default_factory=dict)
    variants: list = field(default_factory=list)
    claims: list = field(default_factory=list)
    figure: str = ""
    path: Path = None
    time_offset: float = 0.0      # s, model time = data time + time_offset (csv stimuli)

    def variant(self, label):
        """The concrete scenario of one variant (by label)."""
        for v in self.variants:
            if v["label"] == label:
                break
        else:
            known = [v["label"] for v in self.variants]
            raise HeadneckError(f"scenario {self.name}: no variant {label!r}; " + (
                f"variants: {known}" if known else "it has no variants"))
        system = v.get("system", self.system)
        params = dict(self.parameters)
        if "parameter_file" in v:         # e.g. a fit's result, shared by active and passive
            base = self.path.parent if self.path is not None else Path.cwd()
            params.update(file_parameters(base / v["parameter_file"],
                                          replace(self, system=system).load_system(),
                                          f"{self.path or self.name}: variant {label!r}: "
                                          f"parameter_file"))
        params.update(v.get("parameters", {}))
        stimuli = dict(self.stimuli, **v.get("stimuli_tables", {}))
        for target in v.get("drop_stimuli", []):     # e.g. no controller in the passive system
            stimuli.pop(target, None)
        metrics = [dict(m, options=dict(m.get("options", {}), **v.get("options", {})))
                   for m in self.metrics]
        return replace(self, parameters=params, stimuli=stimuli, metrics=metrics, variants=[],
                       name=f"{self.name}[{label}]", system=system,
                       record=v.get("record", self.record), limits=v.get("limits", self.limits))

    def load_system(self):
        p = Path(self.system)
        if not p.suffix:
            p = SYSTEM_DIR / f"{self.system}.ssd"
        elif not p.is_absolute() and self.path is not None:
            p = self.path.parent / p
        if not p.exists():
            raise HeadneckError(f"scenario {self.name}: system {self.system!r} not found ({p})")
        return read_ssd(p)

    def stimulus_table(self):
        """(targets, merged Table) of all stimuli, or ([], None).  The merge is cached per
        tuple of Table objects (:func:`_merged`): every run of a scenario shares it."""
        if not self.stimuli:
            return [], None
        targets = list(self.stimuli)
        return targets, _merged([self.stimuli[t] for t in targets])


_MERGED = {}        # tuple of id(Table) -> (the tables, their merge); bounded


def _merged(tables):
    """``merge(tables)``, once per process and tuple of Table objects (the entry holds the
    tables, so their ids stay theirs).  Tables are not changed after they are made."""
    key = tuple(map(id, tables))
    got = _MERGED.get(key)
    if got is None or any(a is not b for a, b in zip(got[0], tables)):
        if len(_MERGED) > 64:
            _MERGED.clear()
        got = (tuple(tables), merge(tables))
        _MERGED[key] = got
    return got[1]


# --- what a scenario file may hold: key -> (check, what is expected) -------------------------
def _string(x):
    return isinstance(x, str)


def _number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _positive(x):
    return _number(x) and x > 0


def _strings(x):
    return isinstance(x, list) and all(isinstance(e, str) for e in x)


def _range(x):
    return isinstance(x, list) and len(x) == 2 and all(map(_number, x)) and x[0] < x[1]


def _table_of(check):
    return lambda x: isinstance(x, dict) and all(check(v) for v in x.values())


def _tables(x):
    return isinstance(x, list) and all(isinstance(e, dict) for e in x)


def _value(x):          # a parameter value: Real/Integer, Boolean or String
    return isinstance(x, (bool, str)) or _number(x)


# (check, expected) or, for tables of entries, (check, expected, what one entry must be)
_TIME = (_positive, "a finite number > 0 [s]")
_RANGES = (_table_of(_range), 'a table like { "plant.phi" = [-3.0, 3.0] }',
           "[low, high] (finite numbers, low < high)")
_PARAMETERS = (_table_of(_value), 'a table like { "controller.K" = 6000.0 }',
               "a finite number, a boolean or a string")
_OPTIONS = (_table_of(lambda x: _number(x) or _string(x) or isinstance(x, bool) or _range(x)),
            "a table like { target = 0.5 }",
            "a finite number, a string, a boolean or [low, high]")
_STIMULI = (_table_of(lambda x: isinstance(x, dict)),
            'a table like { "controller.phi_ref" = { step = { time = 0.0, value = 0.5 } } }',
            "a table holding one stimulus form (see the scenario format)")
_RECORD = (_strings, 'a list of strings ("component.variable")')
_OPS = ("<", ">", "<=", ">=")

SCHEMA = {
    "description": (_string, "a string"),
    "system": (_string, "a string (a system of orchestrator/systems or an .ssd path)"),
    "stop": _TIME, "step": _TIME, "record_interval": _TIME,
    "algorithm": (_string, "a string ('gauss-seidel' or 'jacobi')"),
    "record": _RECORD,
    "plot": (lambda x: _strings(x) and all(e in PANELS for e in x),
             f"a list of panel names from {sorted(PANELS)}"),
    "limits": _RANGES, "end_when": _RANGES,
    "parameters": _PARAMETERS,
    "stimuli": _STIMULI,
    "metrics": (_tables, "an array of tables ([[metrics]] sections)"),
    "variants": (_tables, "an array of tables ([[variants]] sections)"),
    "claims": (_tables, "an array of tables ([[claims]] sections)"),
    "figure": (_string, "a string"),
}
METRIC_SCHEMA = {
    "name": (_string, "a string"), "kind": (lambda x: _string(x) and x in _metrics.KINDS,
                                            f"one of {sorted(_metrics.KINDS)}"),
    "signal": (_string, 'a string (a recorded signal, "|a - b|" or "max(a, b)")'),
    "options": _OPTIONS, "unit": (_string, "a string"), "thesis": (_string, "a string"),
}
VARIANT_SCHEMA = {
    "label": (_string, "a string"), "system": SCHEMA["system"], "record": _RECORD,
    "limits": _RANGES, "drop_stimuli": (_strings, 'a list of strings ("component.input")'),
    "stimuli": _STIMULI, "parameters": _PARAMETERS, "options": _OPTIONS,
    "parameter_file": (_string, "a string (an .ssv file relative to the scenario file)"),
}
CLAIM_SCHEMA = {
    "text": (_string, "a string"), "metric": (_string, "a string (a metric of this scenario)"),
    "op": (lambda x: x in _OPS + ("abs_ratio_between",),
           f"one of {list(_OPS)} or 'abs_ratio_between'"),
    "value": (lambda x: _number(x) or _range(x), "a number, or [low, high] for abs_ratio_between"),
    "trend": (lambda x: x in ("increasing", "decreasing"), "'increasing' or 'decreasing'"),
    "compare_variants": (lambda x: _strings(x) and len(x) == 3 and x[1] in _OPS,
                         f'[variant label, operator ({", ".join(_OPS)}), variant label]'),
    "variant": (_string, "a string (a variant label)"), "other": (_string, "a scenario name"),
    "other_variant": (_string, "a string (a variant label of the other scenario)"),
    "within": (lambda x: isinstance(x, list) and len(x) == 2 and all(map(_number, x))
               and x[1] > 0, "[centre, half-width > 0]"),
}
_TOML_TYPES = {str: "a string", bool: "a boolean", int: "an integer", float: "a float",
               list: "an array", dict: "a table"}


def _shown(value):
    return shown(value, 60)


def unknown_keys(d, allowed, where):
    """Raise HeadneckError for the keys of ``d`` not in ``allowed`` (a typo is never
    ignored), suggesting the closest allowed key; the listing stays one short line."""
    unknown = sorted(set(d) - set(allowed), key=str)
    if not unknown:
        return
    import difflib
    first = unknown[0]
    close = difflib.get_close_matches(str(first), [str(a) for a in allowed], n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    what = (f"unknown key {shown(first)}{hint}" if len(unknown) == 1 else
            f"{len(unknown)} unknown keys: {listing([shown(k) for k in unknown])}"
            f"{hint and f' ({shown(first)}: did you mean {close[0]!r}?)'}")
    raise HeadneckError(f"{where}: {what}; allowed: {listing(sorted(allowed), first=20)}")


MAX_DEPTH = 16          # tables and arrays inside one another; a scenario needs 4


def _depth_problem(d, limit=MAX_DEPTH):
    """The dotted path of a value nested deeper than ``limit``, or None (iterative:
    a 2000-deep file must not exhaust Python's recursion)."""
    todo = [(d, "", 0)]
    while todo:
        value, path, depth = todo.pop()
        if depth > limit:
            return path
        items = (value.items() if isinstance(value, dict) else
                 enumerate(value) if isinstance(value, list) else ())
        for k, v in items:
            if isinstance(v, (dict, list)):
                todo.append((v, f"{path}.{k}" if isinstance(k, str) else f"{path}[{k}]",
                             depth + 1))
    return None


def check_table(d, schema, where, required=()):
    """Raise HeadneckError naming the first key of ``d`` that ``schema`` does not
    allow, lacks, or whose value has the wrong type or range."""
    if not isinstance(d, dict):
        kind = _TOML_TYPES.get(type(d), type(d).__name__)
        raise HeadneckError(f"{where}: expected a table, got {kind} {_shown(d)}")
    unknown_keys(d, schema, where)
    for key in required:
        if key not in d:
            raise HeadneckError(f"{where}: missing key {key!r}")
    for key, value in d.items():
        check, expected, *entry = schema[key]
        if not check(value):
            if entry and isinstance(value, dict):          # name the offending entry
                sub = next(k for k, v in value.items() if not check({k: v}))
                key, value, expected = f'{key}."{sub}"', value[sub], entry[0]
            kind = _TOML_TYPES.get(type(value), type(value).__name__)
            raise HeadneckError(f"{where}: {key} = {_shown(value)} ({kind}): expected {expected}")


def metric_options(kind):
    """{option: (check, expected)} a metric ``kind`` takes (from its function's signature:
    a default's type is the option's type; no default: a number, ``of`` and ``reference``
    strings)."""
    import inspect
    out = {"after": (_number, "a finite number [s]"), "before": (_number, "a finite number [s]")}
    for name, par in list(inspect.signature(_metrics.KINDS[kind]).parameters.items())[2:]:
        default = par.default
        if par.kind is par.VAR_KEYWORD:
            continue
        if name in ("of", "reference", "quantity", "unit", "part") or isinstance(default, str):
            out[name] = (_string, "a string")
        elif isinstance(default, bool):
            out[name] = (lambda x: isinstance(x, bool), "true or false")
        elif isinstance(default, tuple):
            out[name] = (_range, "[low, high] (finite numbers, low < high)")
        else:
            out[name] = _NUMBER
    return out


def check_metric_options(options, kinds, where):
    """Each option against the metrics ``kinds`` it applies to: a key none of them takes
    (a typo) or a value of the wrong type is a HeadneckError naming the metric."""
    takes = {k: metric_options(k) for k in kinds}
    allowed = set().union(*takes.values()) if takes else set()
    unknown_keys(options, allowed, where)
    for key, value in options.items():
        for kind, opts in takes.items():
            if key in opts and not opts[key][0](value):
                raise HeadneckError(f"{where}: option {key} = {_shown(value)}: expected "
                                    f"{opts[key][1]} (for a {kind!r} metric)")


_WRAP_KEY = re.compile(r"^([A-Za-z_]\w*)\.wrap_(flex|ext)_(x|z|radius)$")


def check_wrap_values(params, where):
    """A wrap circle's centre or radius set by a scenario key beyond the plant's reach
    (``physics.WRAP_REACH``, 1 m; the neck is about 0.1 m long): HeadneckError naming
    the key and the file.  The plant refuses it too, at initialisation, but its message
    cannot say which key of which file set it."""
    from plant_src.physics import WRAP_REACH
    centres = {}
    for key, value in params.items():
        m = _WRAP_KEY.match(str(key))
        if not m or not _number(value):
            continue
        if abs(value) > WRAP_REACH:
            what = "radius" if m[3] == "radius" else f"centre {m[3]}"
            raise HeadneckError(f"{where}: {key!r} = {_shown(value)} m: the wrap circle's {what} "
                                f"is beyond {WRAP_REACH} m; expected within {WRAP_REACH} m of the "
                                "frame's origin")
        if m[3] != "radius":
            centres.setdefault((m[1], m[2]), {})[m[3]] = (key, value)
    for xz in centres.values():
        if len(xz) == 2 and math.hypot(xz["x"][1], xz["z"][1]) > WRAP_REACH:
            (kx, x), (kz, z) = xz["x"], xz["z"]
            raise HeadneckError(f"{where}: {kx!r} = {_shown(x)} m, {kz!r} = {_shown(z)} m: the "
                                f"wrap centre lies {math.hypot(x, z):.3g} m from the frame's "
                                f"origin; expected within {WRAP_REACH} m")


def check_scenario(d, where):
    """Every key of a parsed scenario file against the schemas above."""
    check_table(d, SCHEMA, where, required=("system", "stop"))
    names = []
    for i, m in enumerate(d.get("metrics", []), 1):
        here = f"{where}: [[metrics]] #{i}"
        check_table(m, METRIC_SCHEMA, here, required=("kind", "signal"))
        names.append(m.get("name", m["kind"]))
        check_metric_options(m.get("options", {}), [m["kind"]],
                             f"{here} ({names[-1]!r})")
    check_wrap_values(d.get("parameters", {}), f"{where}: [parameters]")
    labels = []
    for i, v in enumerate(d.get("variants", []), 1):
        check_table(v, VARIANT_SCHEMA, f"{where}: [[variants]] #{i}", required=("label",))
        check_wrap_values(v.get("parameters", {}), f"{where}: [[variants]] #{i} parameters")
        check_metric_options(v.get("options", {}), {m["kind"] for m in d.get("metrics", [])},
                             f"{where}: [[variants]] #{i} options")
        if v["label"] in labels:
            raise HeadneckError(f"{where}: [[variants]] #{i}: label {v['label']!r} is used twice")
        labels.append(v["label"])
    for i, c in enumerate(d.get("claims", []), 1):
        here = f"{where}: [[claims]] #{i}"
        check_table(c, CLAIM_SCHEMA, here, required=("text", "metric"))
        if c["metric"] not in names:
            raise HeadneckError(f"{here}: metric {c['metric']!r} is not one of this scenario's "
                                f"metrics {names}")
        if not ({"trend", "compare_variants", "other", "within"} & set(c)) and not (
                ("op" in c and "value" in c)):
            raise HeadneckError(f"{here}: needs op and value, other, trend or compare_variants")
        for key in ("variant", "compare_variants"):
            for label in [c[key]] if key == "variant" and key in c else c.get(key, [])[::2]:
                if label not in labels:
                    raise HeadneckError(f"{here}: {key}: no variant {label!r}; variants: {labels}")


def available():
    """{name: description} of the scenarios shipped with headneck."""
    out = {}
    for f in sorted(SCENARIO_DIR.glob("*.toml")):
        with open(f, "rb") as fh:
            out[f.stem] = tomllib.load(fh).get("description", "")
    return out


def load(name, stimuli=True):
    """Load a scenario by name (shipped) or by path to a .toml file.

    ``stimuli=False`` skips reading the stimuli (an exported archive carries them).
    """
    p = Path(name)
    if p.suffix != ".toml":
        p = SCENARIO_DIR / f"{name}.toml"
    if not p.exists():
        import difflib
        known = list(available())
        close = difflib.get_close_matches(str(name), known, n=3, cutoff=0.6)
        hint = f"; did you mean {' or '.join(close)}?" if close else ""
        raise HeadneckError(f"no scenario {name!r}{hint} (known scenarios: {', '.join(known)})")
    d, time_offset = _parsed(p)
    stimuli = {target: stimulus(spec, p.parent, f"{p}: stimulus {target}")
               for target, spec in d.get("stimuli", {}).items()} if stimuli else {}
    variants = []
    for v in d.get("variants", []):
        v = dict(v)
        if stimuli:
            v["stimuli_tables"] = {t: stimulus(spec, p.parent,
                                               f"{p}: variant {v['label']!r}: stimulus {t}")
                                   for t, spec in v.get("stimuli", {}).items()}
        variants.append(v)
    kw = {k: d[k] for k in ("step", "algorithm", "record", "record_interval", "plot", "claims",
                            "figure") if k in d}
    return Scenario(name=p.stem, description=d.get("description", ""), system=d["system"],
                    stop=float(d["stop"]), parameters=dict(d.get("parameters", {})),
                    stimuli=stimuli, metrics=list(d.get("metrics", [])),
                    limits={k: tuple(v) for k, v in d.get("limits", {}).items()},
                    end_when={k: tuple(v) for k, v in d.get("end_when", {}).items()},
                    variants=variants, path=p, time_offset=time_offset, **kw)


def _squashed(text):
    return "".join(text.split()).casefold()


def match_variant(scn, text):
    """The label of ``scn``'s variant ``text`` names, compared ignoring spacing and case
    ("k=2000" is "K = 2000"); HeadneckError with the closest labels otherwise."""
    import difflib
    labels = [v["label"] for v in scn.variants]
    for lab in labels:
        if _squashed(lab) == _squashed(text):
            return lab
    if not labels:
        raise HeadneckError(f"--variant {text!r}: scenario {scn.name} has no variants")
    close = difflib.get_close_matches(_squashed(text), [_squashed(lab) for lab in labels], n=3,
                                      cutoff=0.5)
    close = [lab for c in close for lab in labels if _squashed(lab) == c]
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    raise HeadneckError(f"--variant: scenario {scn.name}: no variant {text!r}{hint} "
                        f"(variants: {', '.join(repr(lab) for lab in labels)})")


_PARSED = {}        # (absolute path, size, mtime_ns) -> (checked dict, time offset)


def _parsed(p):
    """(dict, time_offset) of a scenario file, parsed and checked once per process and
    file (by path, size and modification time; a changed file is read again); each
    caller gets its own deep copy."""
    try:
        st = os.stat(p)
        key = (os.path.abspath(p), st.st_size, st.st_mtime_ns)
    except OSError:
        key = None
    if key is not None and key in _PARSED:
        d, time_offset = _PARSED[key]
        return _plain_copy(d), time_offset
    try:
        with open(p, "rb") as fh:
            d = tomllib.load(fh)
    except OSError as err:
        raise HeadneckError(f"{p}: cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise HeadneckError(f"{p}: not a TOML file (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as err:
        raise HeadneckError(f"{p}: {err}") from None
    except RecursionError:
        raise HeadneckError(f"{p}: tables or arrays nested too deeply; expected at most "
                            f"{MAX_DEPTH} levels") from None
    deep = _depth_problem(d)
    if deep is not None:
        raise HeadneckError(f"{p}: {shown(deep.lstrip('.'), 60)}: tables or arrays nested "
                            f"more than {MAX_DEPTH} levels deep; expected at most {MAX_DEPTH}")
    check_scenario(d, str(p))
    time_offset = common_time_offset(d, str(p))
    if key is not None:
        if len(_PARSED) > 256:
            _PARSED.clear()
        _PARSED[key] = (_plain_copy(d), time_offset)
    return d, time_offset


def _plain_copy(x):
    """A deep copy of parsed TOML (dicts, lists and immutable values): what
    copy.deepcopy does for it, in a fifth of the time (no memo)."""
    if isinstance(x, dict):
        return {k: _plain_copy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_plain_copy(v) for v in x]
    return x


_NUMBER = (_number, "a finite number")
MAX_POINTS = 10**6      # points of a generated table (half_sine): 200 are plenty
_DURATION = (lambda x: _number(x) and x >= 0, "a finite number >= 0 [s]")
FORMS = {      # form -> {argument: (check, expected)}; any other argument is refused
    "constant": {"value": _NUMBER},
    "step": {"time": _NUMBER, "value": _NUMBER, "before": _NUMBER},
    "pulse": {"start": _NUMBER, "duration": _DURATION, "amplitude": _NUMBER},
    "half_sine": {"start": _NUMBER, "duration": _DURATION, "amplitude": _NUMBER,
                  "points": (lambda x: isinstance(x, int) and not isinstance(x, bool)
                             and 0 < x <= MAX_POINTS, f"an integer from 1 to {MAX_POINTS}")},
    "ramp": {"start": _NUMBER, "rate": _NUMBER, "until": _NUMBER},
    "table": {"times": (lambda x: isinstance(x, list) and bool(x) and all(map(_number, x)),
                        "a non-empty array of finite numbers [s]"),
              "values": (lambda x: isinstance(x, list) and all(map(_number, x)),
                         "an array of finite numbers, one per time")},
    "csv": {"file": (_string, "a string (a path relative to the scenario file)"),
            "time": (_string, "a string (a column name)"),
            "column": (_string, "a string (a column name)"),
            "scale": _NUMBER, "offset": _NUMBER, "time_offset": _NUMBER,
            "derivative": (lambda x: x in (1, 2) and not isinstance(x, bool), "1 or 2 (an integer)"),
            "window": (_positive, "a finite number > 0 [s]"),
            "polyorder": (lambda x: isinstance(x, int) and not isinstance(x, bool),
                          "an integer from the derivative's order to 5")},
}
_NEEDS = {("csv", "window"): "derivative", ("csv", "polyorder"): "derivative"}


def _check_form(kind, a, what):
    if not isinstance(a, dict):
        raise HeadneckError(f"{what}: {kind} = {_shown(a)}: expected a table of its arguments, "
                            f"e.g. {kind} = {{ {', '.join(f'{k} = ...' for k in FORMS[kind])} }}")
    unknown_keys(a, FORMS[kind], f"{what}: {kind}")
    for key, (check, expected) in FORMS[kind].items():
        if key in a and not check(a[key]):
            raise HeadneckError(f"{what}: {kind}.{key} = {_shown(a[key])}: expected {expected}")
    for (form, key), needed in _NEEDS.items():
        if form == kind and key in a and needed not in a:
            raise HeadneckError(f"{what}: {kind}.{key} = {_shown(a[key])} without "
                                f"{kind}.{needed}: {key} only applies to a derivative; "
                                f"expected {needed} = 1 or 2 beside it, or no {key}")


def stimulus(spec, base, what="stimulus"):
    """One stimulus specification (see module doc) as a one-column Table."""
    if not isinstance(spec, dict) or len(spec) != 1:
        raise HeadneckError(f"{what}: give exactly one form, got "
                            f"{sorted(spec) if isinstance(spec, dict) else _shown(spec)}")
    (kind, a), = spec.items()
    if kind in FORMS:
        _check_form(kind, a, what)
    if kind == "csv" or kind not in FORMS:
        return _stimulus(kind, a, base, what)
    # one Table per form and arguments: the runs of a scenario share their tables (and
    # so their merge and its sampling arrays)
    key = (kind, repr(sorted(a.items())))
    if key not in _FORM_TABLES:
        if len(_FORM_TABLES) > 256:
            _FORM_TABLES.clear()
        _FORM_TABLES[key] = _stimulus(kind, a, base, what)
    return _FORM_TABLES[key]


_FORM_TABLES = {}       # (form, its arguments) -> Table, for every form but csv


def _stimulus(kind, a, base, what):
    try:
        if kind == "constant":
            return Table([0.0], [[float(a["value"])]])
        if kind == "step":
            return Table([a["time"], a["time"]], [[a.get("before", 0.0), a["value"]]])
        if kind == "pulse":
            t0, t1 = a["start"], a["start"] + a["duration"]
            amp = a["amplitude"]
            return Table([t0, t0, t1, t1], [[0.0, amp, amp, 0.0]])
        if kind == "half_sine":
            n = int(a.get("points", 200))
            t0, T, amp = a["start"], a["duration"], a["amplitude"]
            ts = [t0 + T * k / n for k in range(n + 1)]
            return Table(ts, [[amp * math.sin(math.pi * k / n) for k in range(n + 1)]])
        if kind == "ramp":
            return Table([a["start"], a["until"]], [[0.0, a["rate"] * (a["until"] - a["start"])]])
        if kind == "table":
            return Table([float(x) for x in a["times"]], [[float(x) for x in a["values"]]])
        if kind == "csv":
            return _csv_stimulus(base / a["file"], a, what)
    except KeyError as err:
        raise HeadneckError(f"{what}: form {kind!r} needs key {err}") from None
    except StimuliError as err:
        raise HeadneckError(f"{what}: {err}") from None
    raise HeadneckError(f"{what}: unknown form {kind!r}; expected constant, step, pulse, "
                        "half_sine, ramp, table or csv")


_CSV_TABLES = {}     # (absolute path, size, mtime_ns, the csv form's arguments) -> Table


def _csv_stimulus(path, a, what):
    """The Table of a csv stimulus, read (and differentiated) once per process, file and
    arguments: cached by path, size and modification time, so a changed file is read
    again.  Errors as :func:`stimulus`."""
    try:
        st = os.stat(path)
        key = (os.path.abspath(path), st.st_size, st.st_mtime_ns, repr(sorted(a.items())))
    except OSError:
        key = None          # read_rows names the problem
    if key is not None and key in _CSV_TABLES:
        return _CSV_TABLES[key]
    try:
        header, rows = read_rows(path)
        tcol, col = a.get("time", "time"), a["column"]
        scale, offset = float(a.get("scale", 1.0)), float(a.get("offset", 0.0))
        tshift = float(a.get("time_offset", 0.0))
        raw = column(path, header, rows, tcol)
        _check_times(path, rows, raw, tcol, header)
        times = [t + tshift for t in raw]
        values = [y * scale + offset for y in column(path, header, rows, col)]
        if "derivative" in a:
            values = derivative(times, values, a, f"{what}: {a['file']} column {col!r}")
        table = Table(times, [values])
    except KeyError as err:
        raise HeadneckError(f"{what}: form 'csv' needs key {err}") from None
    except StimuliError as err:
        raise HeadneckError(f"{what}: {err}") from None
    if key is not None:
        if len(_CSV_TABLES) > 256:
            _CSV_TABLES.clear()
        _CSV_TABLES[key] = table
    return table


def _check_times(path, rows, times, tcol, header):
    """A csv stimulus' time column: at least one row, never decreasing; StimuliError
    naming the file, the line and the column (the Table's own check cannot)."""
    if not rows:
        raise StimuliError(f"{path}: no rows under the header; expected one row per time "
                           f"(columns {', '.join(header)})")
    j = header.index(tcol) + 1
    for (line, _), prev, t in zip(rows[1:], times, times[1:]):
        if t < prev:
            raise StimuliError(f"{path}, line {line}, column {j} ({tcol!r}): time {t!r} after "
                               f"{prev!r}; expected non-decreasing times")


def derivative(times, values, spec, what="csv stimulus"):
    """The ``spec["derivative"]``-th time derivative (1 or 2) of values sampled on a uniform
    grid, by a Savitzky-Golay filter (``window`` [s], default 0.021; ``polyorder``, default 3;
    see the module doc).  Units: value unit per s^order."""
    order, window = spec["derivative"], float(spec.get("window", 0.021))
    polyorder = spec.get("polyorder", 3)
    if order not in (1, 2):
        raise ValueError(f"{what}: derivative = {order!r}; expected 1 or 2")
    if not isinstance(polyorder, int) or not order <= polyorder <= 5:
        raise ValueError(f"{what}: polyorder = {polyorder!r}; expected an integer from {order} to 5")
    t = np.asarray(times, float)
    dt = np.diff(t)
    if len(t) < 3 or dt.min() <= 0 or np.ptp(dt) > 1e-6 * dt.mean():
        raise ValueError(f"{what}: derivative needs a uniform, increasing time grid")
    n = int(round(window / dt.mean())) // 2 * 2 + 1     # odd number of samples
    if not polyorder < n <= len(t):
        raise ValueError(f"{what}: window = {window} s holds {n} samples; expected more than "
                         f"polyorder = {polyorder} and at most the table's {len(t)}")
    delta = (float(t[-1]) - float(t[0])) / (len(t) - 1)     # not dt.mean(): see smoothing
    return savgol_derivative(values, n, polyorder, order, delta)


def common_time_offset(d, where):
    """The one ``time_offset`` [s] of every csv stimulus of a scenario file's dict ``d``
    (base and variants; absent = 0); 0 without csv stimuli.  ValueError on a mixture."""
    found = {}
    specs = [("stimuli", t, s) for t, s in d.get("stimuli", {}).items()]
    specs += [(f"variant {v.get('label')!r}", t, s)
              for v in d.get("variants", []) for t, s in v.get("stimuli", {}).items()]
    for owner, target, spec in specs:
        if isinstance(spec, dict) and isinstance(spec.get("csv"), dict):
            found.setdefault(float(spec["csv"].get("time_offset", 0.0)), []).append(
                f"{owner} {target}")
    if len(found) > 1:
        listing = "; ".join(f"{v:g} s at {', '.join(w)}" for v, w in sorted(found.items()))
        raise ValueError(f"{where}: csv stimuli have different time_offset values ({listing}); "
                         "expected one value on every csv stimulus of the scenario "
                         "(model time = data time + time_offset)")
    return next(iter(found), 0.0)


FAMILY = SYSTEM_DIR / "closed_loop.ssd"      # its components: the closed-loop family


def file_parameters(path, system, where="parameter file", check=True):
    """{"comp.var": value} of an SSV parameter file, for a run of ``system``.

    One file serves every member of the closed-loop family (a fit's result applies to
    the active and the passive neck): an entry for a component the system lacks is
    skipped when that component is one of the closed-loop system's (``controller.*`` in the
    plant-only passive system); any other component (a misspelling) is an error naming it.
    With ``check`` every entry is checked against the components' interfaces (a name
    the FMU lacks, a value of the wrong FMI type), so that the error names ``where``
    and the file; pass False when a component will be swapped for another FMU.
    """
    from orchestrator.cosim.ssp import read_ssv
    try:
        values = read_ssv(path)
    except (ValueError, OSError) as err:
        raise HeadneckError(f"{where}: {err}") from None
    family = set(read_ssd(FAMILY).components)
    out = {}
    for name, value in values.items():
        comp = name.partition(".")[0]
        if comp in system.components:
            out[name] = value
        elif comp not in family:
            raise HeadneckError(f"{where}: {path}: parameter {name!r} names component {comp!r}, "
                                f"which is neither in system {system.name} "
                                f"({sorted(system.components)}) nor in the closed-loop family "
                                f"({sorted(family)})")
    if check:
        problems = _file_problems(out, system)
        if problems:
            many = f"{len(problems)} problems: " if len(problems) > 1 else ""
            raise HeadneckError(f"{where}: {path}: {many}" + "; ".join(problems[:LISTED])
                                + (f"; ... and {len(problems) - LISTED} more"
                                   if len(problems) > LISTED else ""))
    return out


def _file_problems(values, system):
    """What is wrong with a parameter file's entries for ``system`` (messages as the
    master's check_wiring words them, with the closest names)."""
    import difflib
    from orchestrator.cosim.components import value_problem
    from orchestrator.params import settable
    known = settable(system)
    problems = []
    for name, value in values.items():
        comp, _, var = name.partition(".")
        if comp not in known:
            continue
        if var not in known[comp]:
            close = difflib.get_close_matches(var, list(known[comp]), n=3, cutoff=0.6)
            hint = f" (did you mean {' or '.join(f'{comp}.{c}' for c in close)}?)" if close else ""
            problems.append(f"parameter {name}: {comp} ({Path(system.components[comp].source).name})"
                            f" has no variable {var!r}{hint}")
            continue
        wrong = value_problem(value, known[comp][var])
        if wrong:
            problems.append(f"parameter {name} = {shown(value)}: expected {wrong}")
    return problems


def parse_value(text):
    """A parameter value as written on a command line or in a CSV cell: int, else float,
    else the text itself (a String parameter such as ``tau_rule``)."""
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parameters_by_component(flat):
    """{"comp.var": v} -> {"comp": {"var": v}}; names must be qualified."""
    out = {}
    for name, value in flat.items():
        comp, dot, var = name.partition(".")
        if not dot or not var:
            raise HeadneckError(f"parameter {name!r}: expected COMPONENT.VARIABLE")
        out.setdefault(comp, {})[var] = value
    return out


def signal(result, spec):
    """A recorded signal by name, ``|a - b|`` or ``max(a, b)`` of two recorded signals."""
    spec = spec.strip()
    if spec.startswith("|") and spec.endswith("|") and " - " in spec:
        a, b = (x.strip() for x in spec[1:-1].split(" - "))
        return np.abs(result[a] - result[b])
    if spec.startswith("max(") and spec.endswith(")"):
        a, b = (x.strip() for x in spec[4:-1].split(","))
        return np.maximum(result[a], result[b])
    return result[spec]


def variable_unit(system, name):
    """The unit of ``component.variable`` of ``system`` (an ssp.System) from its FMU's
    interface table ("" when unknown: a foreign FMU, a name that is not a variable)."""
    from orchestrator import params as _params
    comp, _, var = name.strip().partition(".")
    if comp not in system.components:
        return ""
    try:
        cls = _params._slave_class(Path(system.components[comp].source).stem)
    except Exception:               # noqa: BLE001 -- a foreign FMU: no unit to show
        return ""
    return next((v.unit for v in cls.INTERFACE if v.name == var), "")


def signal_unit(system, spec):
    """The unit of a metric's signal: a name, ``|a - b|`` or ``max(a, b)`` (the forms of
    :func:`signal`; both operands share the unit)."""
    spec = spec.strip()
    if spec.startswith("|") and " - " in spec:
        spec = spec[1:-1].split(" - ")[0]
    elif spec.startswith("max(") and spec.endswith(")"):
        spec = spec[4:-1].split(",")[0]
    return variable_unit(system, spec)


RATIO_KINDS = ("roughness",)      # metrics.KINDS whose value has no unit and no UNITS entry


def metric_units(scn):
    """{metric name: SI unit} of the scenario's metrics: the spec's ``unit``, else
    ``metrics.UNITS`` of its kind, else the unit of the signal it measures (``final``,
    ``peak``, ``p2p``, ...; ``value_at_exceed``: of its ``of`` signal); "" when unknown
    (an analytic system has no interface tables).  What people read converts these
    (``metrics.shown``: rad -> deg, s -> ms); files keep them."""
    system = None if scn.system.startswith("analytic:") else scn.load_system()
    out = {}
    for m in scn.metrics:
        unit = m.get("unit") or _metrics.UNITS.get(m["kind"])
        if unit is None:
            of = m.get("options", {}).get("of", m["signal"]) if m["kind"] == "value_at_exceed" \
                else m["signal"]
            unit = "1" if m["kind"] in RATIO_KINDS else \
                signal_unit(system, of) if system is not None else ""
        out[m.get("name", m["kind"])] = unit
    return out


def evaluate_metrics(scn, result):
    """[(name, value, unit, spec)] of the scenario's metrics on a result."""
    out = []
    t = result["time"]
    for m in scn.metrics:
        options = dict(m.get("options", {}))
        if "of" in options:                 # a second signal, by name
            options["of"] = signal(result, options["of"])
        if "reference" in options and scn.path is not None:    # a table, relative to the file
            options["reference"] = str(scn.path.parent / options["reference"])
        options.setdefault("time_offset", scn.time_offset)     # data-time metrics
        name = m.get("name", m["kind"])
        try:
            value = _metrics.evaluate(m["kind"], t, signal(result, m["signal"]), **options)
        except (TypeError, ValueError, KeyError, OSError) as err:
            where = f"{scn.path}: " if scn.path is not None else ""
            text = err.strerror if isinstance(err, OSError) and err.strerror else err
            fname = f"{err.filename}: " if isinstance(err, OSError) and err.filename else ""
            raise HeadneckError(f"{where}metric {name!r} ({m['kind']}): {fname}{text}") from None
        out.append((name, value, m.get("unit", _metrics.UNITS.get(m["kind"], "")), m))
    return out
