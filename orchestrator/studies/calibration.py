"""Constrained, multi-scenario calibration with several seeds (``headneck calibrate``).

A calibration is a TOML spec (``orchestrator/calibrations/*.toml``)::

    description = "..."
    params = ["plant.joint_c=5:60", "plant.Fmax_ext=800:2500", ...]   # fitted (C.P=LOW:HIGH[:log])
    [fixed]                      # set in every run: structure switches, literature values
    "plant.path_ext" = "wrap"
    [tied]                       # copies of a fitted or fixed value: the observer's internal
    "observer.Fmax_ext" = "plant.Fmax_ext"    # model keeps the plant's muscles
    # or a value derived by a rule (TIE_RULES): the lumped joint of two joints in series
    "observer.joint_c" = { series_quadratic = ["plant.joint_c_lower", "plant.joint_c_upper"] }
    [objective]                  # a rating in [0, 1], maximised
    scenario = "validate_nbdl15"
    variant = "thesis-active"
    metric = "iso_rotation"
    # or several ratings combined into one (COMBINE): "min", the lowest of them (every
    # term must be good: a severity cannot be traded for another), or "mean"
    #   [objective]
    #   combine = "min"
    #   [[objective.terms]]
    #   scenario = "validate_nbdl15"
    #   ...
    #   [[objective.terms]]
    #   scenario = "validate_nbdl12"
    #   ...
    [[constraints]]              # each must hold with the same parameters
    scenario = "strength"
    variant = "extension strength (flexing load)"
    metric = "strength"
    min = 25.0                   # and/or max; the scale of a violation is max - min (or |bound|)
    max = 53.0
    parameters = { "controller.u_max" = 1.0 }   # optional: on top of the point, this run only
    [[predictions]]              # recorded per point, no effect on the cost
    scenario = "validate_nbdl15"
    variant = "thesis-active"
    metric = "peak_rotation"

Every check runs the scenario's variant *as a base* with the point's values (fixed, fitted,
tied) set on top: ``validate_nbdl15[thesis-active]`` is the thesis' set-up of the 15 g run,
not the thesis' neck.  Besides the scenario's own metrics a check may name a metric of
:data:`DERIVED`, computed here from the run (``peak_passive_force_ext``: the extensor's peak
passive force over the run / its Fmax; ``max = 1.0`` is "no end-stop in the muscle").

Cost of a point (minimised by ``scipy.optimize.differential_evolution``):

* every constraint met: ``1 - rating`` (in [0, 1]);
* otherwise ``2 + sum of violations / scale``, and the remaining constraints are not run
  (they are run in the spec's order, so put the cheap ones first); a metric that is nan
  (never settles, never crosses) or a run that fails counts as a violation of 1.
  Any infeasible point therefore costs more than any feasible one (a feasibility-first
  rule, Deb 2000), while the sum still points DE towards the feasible region.

The rating of a point with several objective terms is their combination (``combine``); a term
whose run failed (nan) makes the rating nan (cost 3).  Every term's own value is a column of
``evaluations.csv``.

Several seeds: DE runs once per seed, each to convergence: scipy's rule, the standard
deviation of the population's costs <= ``atol + tol * |mean|``, or ``maxiter``
generations (the seed is then reported as not converged).  Every evaluated point is
streamed to ``evaluations.csv`` (parameters, cost, rating, every constraint and prediction
metric), so a killed calibration keeps what it computed and the identifiability analysis
(:func:`identifiability`) can use all of them.

Python entry point::

    from orchestrator.studies import calibration
    res = calibration.calibrate("orchestrator/calibrations/one_pivot.toml", seeds=[1, 2, 3],
                                out="out/cal", workers=2)
"""
import csv
from dataclasses import dataclass, field, replace
import functools
import math
from pathlib import Path
import sys
import time

import numpy as np

from orchestrator.studies.study import parse_param, provenance, scenario_of, write_json

NEAR_BEST = 0.01            # parameter sets within this of the best rating are "as good"


# --- the spec ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Check:
    """One metric of one scenario run: a constraint (min/max) or a prediction."""

    scenario: str
    variant: str
    metric: str
    min: float = None
    max: float = None
    stop: float = None          # s; a shorter run than the scenario's (tests, cheap checks)
    parameters: tuple = ()      # ((name, value), ...) on top of the point, for this run only

    @property
    def label(self):
        v = f"[{self.variant}]" if self.variant else ""
        return f"{self.scenario}{v}:{self.metric}"

    def scale(self):
        if self.min is not None and self.max is not None:
            return self.max - self.min
        bound = self.min if self.min is not None else self.max
        return abs(bound) if bound else 1.0

    def violation(self, value):
        """0 if ``value`` meets the bounds, else how far outside, in units of :meth:`scale`
        (1 for nan)."""
        if value is None or not math.isfinite(value):
            return 1.0
        v = 0.0
        if self.min is not None and value < self.min:
            v = self.min - value
        if self.max is not None and value > self.max:
            v = value - self.max
        return v / self.scale()

    def describe(self):
        lo = "" if self.min is None else f"{self.min:g} <= "
        hi = "" if self.max is None else f" <= {self.max:g}"
        stop = "" if self.stop is None else f" (run to {self.stop:g} s)"
        return f"{lo}{self.label}{hi}{stop}"


def _lowest(values):
    return min(values)


def _mean(values):
    return sum(values) / len(values)


# [objective] combine = RULE: how several ratings become the one DE maximises
COMBINE = {"min": _lowest, "mean": _mean}


@dataclass(frozen=True)
class Objective:
    """The rating DE maximises: one check, or several combined by ``combine`` (COMBINE)."""

    terms: tuple                # (Check, ...)
    combine: str = "min"

    def rating(self, values):
        """The combined rating of the terms' values (in the order of ``terms``); nan when any
        is nan (a failed run is not averaged away)."""
        values = [float(v) for v in values]
        if not values or not all(math.isfinite(v) for v in values):
            return math.nan
        return COMBINE[self.combine](values)

    @property
    def label(self):
        if len(self.terms) == 1:
            return self.terms[0].label
        return f"{self.combine}({', '.join(t.label for t in self.terms)})"

    def describe(self):
        return self.label

    @property
    def scenarios(self):
        """The terms' scenarios, each once, in order: the data sets the objective rates."""
        return list(dict.fromkeys(t.scenario for t in self.terms))


@dataclass
class Spec:
    path: str
    description: str
    params: list                 # [Param]
    fixed: dict                  # {name: value}
    objective: Objective         # (a Check is taken as the objective of one term)
    constraints: list            # [Check]
    predictions: list = field(default_factory=list)
    tied: dict = field(default_factory=dict)     # {name: source name, or (rule, [source names])}
    swaps: dict = field(default_factory=dict)    # {component: FMU name in fmus/}: every run

    def __post_init__(self):
        if isinstance(self.objective, Check):
            self.objective = Objective((self.objective,))

    def checks(self):
        """Every check, each once: constraints, objective terms, predictions (the columns
        of evaluations.csv, in that order)."""
        out = {}
        for c in self.constraints + list(self.objective.terms) + self.predictions:
            out.setdefault(c.label, c)
        return list(out.values())

    def point(self, fitted):
        """Every parameter value of a run: fixed, fitted, and the tied copies."""
        values = dict(self.fixed, **fitted)
        for name, source in self.tied.items():
            if isinstance(source, str):
                values[name] = values[source]
            else:
                rule, names = source
                values[name] = TIE_RULES[rule](*(values[n] for n in names))
        return values


def _series_quadratic(*cs):
    from plant_src.physics import series_quadratic_stiffness
    return series_quadratic_stiffness(*cs)


# [tied] NAME = { RULE = [SOURCES] }: a value derived from fitted or fixed ones
TIE_RULES = {"series_quadratic": _series_quadratic}


def _check(entry, where, bounds):
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected a table with scenario, metric")
    allowed = ({"scenario", "variant", "metric", "stop", "parameters"}
               | ({"min", "max"} if bounds else set()))
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r}; expected {', '.join(sorted(allowed))}")
    for key in ("scenario", "metric"):
        if not isinstance(entry.get(key), str):
            raise ValueError(f"{where}: {key} must be a string")
    lo, hi = entry.get("min"), entry.get("max")
    for name, b in (("min", lo), ("max", hi)):
        if b is not None and (isinstance(b, bool) or not isinstance(b, (int, float))
                              or not math.isfinite(b)):
            raise ValueError(f"{where}: {name} = {b!r}: expected a finite number")
    if bounds and lo is None and hi is None:
        raise ValueError(f"{where}: a constraint needs min, max or both")
    if lo is not None and hi is not None and not lo < hi:
        raise ValueError(f"{where}: min {lo:g} must be below max {hi:g}")
    stop = entry.get("stop")
    if stop is not None and (isinstance(stop, bool) or not isinstance(stop, (int, float))
                             or not 0 < stop < math.inf):
        raise ValueError(f"{where}: stop = {stop!r}: expected a positive time in s")
    # a run's own settings on top of the point: a voluntary task (strength, the step) at the
    # full reflex authority while the impacts are rated with the fitted cap
    parameters = entry.get("parameters", {})
    if not isinstance(parameters, dict) or not all(
            isinstance(v, (int, float, str)) and not isinstance(v, bool)
            for v in parameters.values()):
        raise ValueError(f"{where}: parameters = {parameters!r}: expected a table of "
                         "\"component.parameter\" = number or string")
    return Check(entry["scenario"], entry.get("variant"), entry["metric"],
                 None if lo is None else float(lo), None if hi is None else float(hi),
                 None if stop is None else float(stop), tuple(sorted(parameters.items())))


def _objective(entry, where):
    """[objective]: one check (scenario, variant, metric, stop), or ``combine`` and
    ``[[objective.terms]]``."""
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected a table with scenario, metric")
    if "terms" not in entry:
        if "combine" in entry:
            raise ValueError(f"{where}: combine = {entry['combine']!r} needs [[objective.terms]] "
                             "(several checks to combine)")
        return Objective((_check(entry, where, False),))
    unknown = sorted(set(entry) - {"terms", "combine"})
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r} beside [[objective.terms]]; "
                         "expected combine and terms (the scenario, variant and metric go "
                         "into each term)")
    terms = entry["terms"]
    if not isinstance(terms, list) or not terms:
        raise ValueError(f"{where}: terms must be one or more [[objective.terms]] tables")
    checks = tuple(_check(t, f"{where}: terms[{i}]", False) for i, t in enumerate(terms))
    combine = entry.get("combine")
    if combine is None and len(checks) > 1:
        raise ValueError(f"{where}: {len(checks)} terms need a combine rule; expected combine = "
                         f"{' or '.join(repr(k) for k in COMBINE)}")
    if combine is not None and combine not in COMBINE:
        raise ValueError(f"{where}: combine = {combine!r}; expected "
                         f"{' or '.join(repr(k) for k in COMBINE)}")
    labels = [c.label for c in checks]
    twice = sorted({x for x in labels if labels.count(x) > 1})
    if twice:
        raise ValueError(f"{where}: the term {twice[0]} is listed twice")
    return Objective(checks, combine or "min")


def load_spec(path):
    """Read a calibration spec (ValueError naming the file and the bad entry)."""
    from orchestrator.tomlreader import tomllib
    path = Path(path)
    try:
        with open(path, "rb") as f:
            d = tomllib.load(f)
    except OSError as err:
        raise ValueError(f"calibration spec {path}: cannot read it ({err.strerror})") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"calibration spec {path}: not valid TOML ({err})") from None
    known = {"description", "params", "fixed", "tied", "swaps", "objective", "constraints",
             "predictions"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"calibration spec {path}: unknown key {unknown[0]!r}; "
                         f"expected {', '.join(sorted(known))}")
    if "objective" not in d or not d.get("params"):
        raise ValueError(f"calibration spec {path}: needs params and an [objective]")
    try:
        params = [parse_param(p) for p in d["params"]]
    except ValueError as err:
        raise ValueError(f"calibration spec {path}: {err}") from None
    if any(p.discrete for p in params):
        raise ValueError(f"calibration spec {path}: every param needs a range LOW:HIGH")
    spec = Spec(str(path), str(d.get("description", "")), params, dict(d.get("fixed", {})),
                _objective(d["objective"], f"{path}: [objective]"),
                [_check(c, f"{path}: constraints[{i}]", True)
                 for i, c in enumerate(d.get("constraints", []))],
                [_check(c, f"{path}: predictions[{i}]", False)
                 for i, c in enumerate(d.get("predictions", []))],
                dict(d.get("tied", {})), dict(d.get("swaps", {})))
    from orchestrator import build
    for comp, fmu in spec.swaps.items():
        if not isinstance(fmu, str) or not (build.FMU_DIR / f"{fmu}.fmu").exists():
            raise ValueError(f"calibration spec {path}: [swaps] {comp} = {fmu!r}: expected the name "
                             f"of an FMU in {build.FMU_DIR} (run `headneck build`)")
    sources = set(spec.fixed) | {p.name for p in params}
    for name, source in list(spec.tied.items()):
        spec.tied[name] = _tie(path, name, source, sources)
        if name in sources:
            raise ValueError(f"calibration spec {path}: [tied] {name} is also fitted or fixed")
    _check_metrics(spec)
    return spec


def _tie(path, name, source, sources):
    """A [tied] entry: the name of a fitted or fixed parameter, or { RULE = [NAMES] }."""
    where = f"calibration spec {path}: [tied] {name}"
    if isinstance(source, str):
        if source not in sources:
            raise ValueError(f"{where} = {source!r}: expected the name of a fitted or fixed "
                             "parameter")
        return source
    if not isinstance(source, dict) or len(source) != 1:
        raise ValueError(f"{where} = {source!r}: expected the name of a fitted or fixed "
                         f"parameter or {{ RULE = [NAMES] }} (rules: {', '.join(TIE_RULES)})")
    (rule, names), = source.items()
    if rule not in TIE_RULES:
        raise ValueError(f"{where}: unknown rule {rule!r}; expected {', '.join(TIE_RULES)}")
    if (not isinstance(names, list) or len(names) < 2
            or not all(isinstance(n, str) and n in sources for n in names)):
        raise ValueError(f"{where}: {rule} = {names!r}: expected a list of two or more fitted "
                         "or fixed parameter names")
    return rule, list(names)


def _check_metrics(spec):
    """Every named scenario, variant and metric exists: refused before any cluster starts."""
    for c in spec.checks():
        try:
            scn = scenario_of(c.scenario, c.variant)
        except (ValueError, KeyError) as err:
            raise ValueError(f"calibration spec {spec.path}: {c.label}: {err}") from None
        names = [m.get("name", m["kind"]) for m in scn.metrics]
        if c.metric not in names and c.metric not in DERIVED:
            raise ValueError(f"calibration spec {spec.path}: {c.label}: no metric {c.metric!r}; "
                             f"the scenario has {', '.join(names)} (and the calibration's own "
                             f"{', '.join(DERIVED)})")


# --- metrics the calibration derives from a run ------------------------------------------------
def _peak_passive_force(muscle):
    """The peak parallel-element (passive) force of ``muscle`` over the whole run, as a
    fraction of its Fmax [1], from its recorded length and the run's muscle parameters (the
    plant's own law, plant_src.physics.passive_force; the tendon is rigid: fibre length =
    L - Lts).  Thelen 2003's passive force reaches Fmax at the strain eps0 by definition, so
    ``max = 1.0`` bounds the fibre to his strain: no end-stop in the muscle (what
    tests/test_validation.py checks for the shipped files at 15 g)."""
    signal = f"plant.L_{muscle}"

    def metric(outcome, values):
        from plant_src import physics
        p = _muscle_parameters(outcome, values)
        fmax, L0, Lts = (float(p[f"{k}_{muscle}"]) for k in ("Fmax", "L0", "Lts"))
        c1, c2 = physics.pe_constants(float(p[f"PEMAX_{muscle}"]), float(p[f"PES_{muscle}"]))
        onset = float(p[f"pe_slack_{muscle}"])
        L_r = (np.asarray(outcome.result[signal], dtype=float) - Lts) / L0
        return max(physics.passive_force(float(x), fmax, c1, c2, onset=onset)
                   for x in L_r) / fmax

    metric.record = signal
    return metric


def _muscle_parameters(outcome, values):
    """{name: value} of the plant's muscle parameters in a run: the plants' defaults (one
    table for both, plant_interface.MUSCLE_PARAMETERS), the system's bindings, the
    scenario's parameters (and parameter file), the point's values, in that order."""
    from plant_src.plant_interface import MUSCLE_PARAMETERS
    p = {v.name: v.start for v in MUSCLE_PARAMETERS}
    scn = outcome.scenario
    plant = scn.load_system().components.get("plant")
    p.update(plant.parameters if plant is not None else {})
    for source in (scn.parameters, values):
        p.update({k.split(".", 1)[1]: v for k, v in source.items() if k.startswith("plant.")})
    return p


# metric name -> f(outcome, values) with .record (the signal it needs recorded); unit 1
DERIVED = {"peak_passive_force_ext": _peak_passive_force("ext"),
           "peak_passive_force_flex": _peak_passive_force("flex")}


# --- one point, on a worker ------------------------------------------------------------------
def run_metrics(scenario, variant, names, values, stop=None, swaps=None):
    """Run one scenario variant with ``values``; {metric: value} of the metrics ``names``
    only (the others, e.g. 15 ISO ratings, are not computed; a name of :data:`DERIVED` is
    computed from the run).  A value for a component of the closed-loop family that this
    system lacks (``controller.*`` in the plant-only passive system) is left out, as a
    parameter file's is (scenario.file_parameters).  A failed run or a crossed limit gives
    nan for every name, with the message."""
    from orchestrator.experiments import runner
    from orchestrator.cosim.master import ConfigurationError, SimulationError
    scn = scenario_of(scenario, variant)
    scn = replace(scn, metrics=[m for m in scn.metrics if m.get("name", m["kind"]) in names])
    if stop is not None:
        scn = replace(scn, stop=stop)
    derived = [n for n in names if n in DERIVED and n not in
               {m.get("name", m["kind"]) for m in scn.metrics}]
    try:
        if not scn.system.startswith("analytic:"):
            present, family = set(scn.load_system().components), _family()
            values = {k: v for k, v in values.items()
                      if k.partition(".")[0] in present or k.partition(".")[0] not in family}
        outcome = runner.run(scn, mode="inprocess", overrides=values, swaps=_fmus(swaps),
                             add_record=list(dict.fromkeys(DERIVED[n].record for n in derived)))
        out = {n: float(v) for n, v, _, _ in outcome.metrics}
        out.update({n: float(DERIVED[n](outcome, values)) for n in derived})
    except (SimulationError, ConfigurationError, ValueError) as err:
        return {n: math.nan for n in names}, " ".join(str(err).split())[:300]
    return out, ""


@functools.lru_cache(maxsize=1)
def _family():
    """The components of the closed-loop family (scenario.FAMILY), read once per process."""
    from orchestrator.experiments.scenario import FAMILY, read_ssd
    return frozenset(read_ssd(FAMILY).components)


def _fmus(swaps):
    if not swaps:
        return None
    from orchestrator import build
    return {comp: str(build.FMU_DIR / f"{fmu}.fmu") for comp, fmu in swaps.items()}


@dataclass
class PointJob:
    """Picklable: evaluate the unit-cube point ``u`` of a spec (cost and every metric)."""

    spec: Spec

    def values(self, u):
        out = {}
        for p, x in zip(self.spec.params, u):
            lo, hi = p.bounds()
            out[p.name] = p.value(lo + (hi - lo) * min(max(float(x), 0.0), 1.0))
        return out

    def __call__(self, u):
        t0 = time.perf_counter()
        values = self.spec.point(self.values(u))
        row, messages, violation, skipped = {}, [], 0.0, 0
        objective = self.spec.objective
        by_run = _group(self.spec.checks())
        ran = {}

        def metric(c):
            key = (c.scenario, c.variant, c.stop, c.parameters)
            if key not in ran:
                ran[key], msg = run_metrics(c.scenario, c.variant, by_run[key],
                                            dict(values, **dict(c.parameters)), c.stop,
                                            self.spec.swaps)
                if msg:
                    messages.append(f"{c.scenario}[{c.variant}]: {msg}")
            return ran[key][c.metric]

        for i, c in enumerate(self.spec.constraints):
            v = metric(c)
            row[c.label] = v
            violation += c.violation(v)
            if violation > 0:
                skipped = len(self.spec.constraints) - i - 1
                break
        feasible = violation == 0.0
        rating = math.nan
        if feasible:
            for c in objective.terms:
                row[c.label] = metric(c)
            rating = objective.rating([row[c.label] for c in objective.terms])
            for c in self.spec.predictions:
                row[c.label] = metric(c)
        if not feasible:
            cost = 2.0 + violation + skipped
        elif math.isfinite(rating):
            cost = 1.0 - rating
        else:                       # constraints met but the objective's run failed
            cost = 3.0
        return {"cost": cost, "feasible": feasible and math.isfinite(rating), "rating": rating,
                "metrics": row, "values": self.values(u), "message": "; ".join(messages),
                "wall_s": time.perf_counter() - t0}


def _group(checks):
    """{(scenario, variant, stop, parameters): [metric names]}: each scenario variant runs once
    per point (and once more per distinct set of its own parameters)."""
    out = {}
    for c in checks:
        names = out.setdefault((c.scenario, c.variant, c.stop, c.parameters), [])
        if c.metric not in names:
            names.append(c.metric)
    return out


# --- the calibration ---------------------------------------------------------------------------
class _Evaluations:
    """Every evaluated point, kept in memory and appended (flushed) to evaluations.csv."""

    def __init__(self, path, spec):
        self.rows, self.spec, self.file = [], spec, None
        self.fields = (["seed", "generation", "cost", "feasible", "rating"]
                       + [p.name for p in spec.params]
                       + [c.label for c in spec.checks()]
                       + ["wall_s", "message"])
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.file = open(path, "w", newline="")
            self.writer = csv.DictWriter(self.file, self.fields)
            self.writer.writeheader()
            self.file.flush()

    def add(self, seed, generation, r):
        row = {"seed": seed, "generation": generation, "cost": r["cost"],
               "feasible": int(r["feasible"]), "rating": r["rating"], "wall_s": r["wall_s"],
               "message": r["message"]}
        row.update(r["values"])
        row.update({k: v for k, v in r["metrics"].items() if k in self.fields})
        self.rows.append(row)
        if self.file is not None:
            self.writer.writerow(row)
            self.file.flush()

    def close(self):
        if self.file is not None:
            self.file.close()


class _Mapper:
    """scipy's ``workers=``: the population on the engine; records every point."""

    def __init__(self, engine, evaluations, bar, spec):
        self.engine, self.evaluations, self.bar, self.job = engine, evaluations, bar, PointJob(spec)
        self.seed, self.generation, self.nfev = None, 0, 0

    def __call__(self, func, iterable):
        items = [np.asarray(x, dtype=float) for x in iterable]
        results = self.engine.map(self.job, items)      # ``func`` is scipy's wrapper of _Cost
        for r in results:
            self.evaluations.add(self.seed, self.generation, r)
        self.nfev += len(items)
        self.generation += 1
        self.bar.update(len(items))
        return [r["cost"] for r in results]


@dataclass
class _Cost:
    """What DE calls: a marker carrying the spec (the mapper runs :class:`PointJob`)."""

    spec: Spec

    def __call__(self, u):          # only if scipy ever calls it serially
        return PointJob(self.spec)(u)["cost"]


@dataclass
class SeedResult:
    seed: int
    best: dict
    cost: float
    rating: float
    nfev: int
    generations: int
    converged: bool
    message: str


@dataclass
class CalibrationResult:
    spec: Spec
    seeds: list                  # [SeedResult]
    best: dict                   # fitted values of the best seed
    rating: float
    evaluations: list            # every evaluated point (rows of evaluations.csv)
    table: dict                  # identifiability (see identifiability())
    files: list
    out: Path = None


def calibrate(spec, *, seeds=(1, 2, 3, 4, 5), popsize=8, maxiter=40, tol=0.01, atol=0.002,
              workers=None, scheduler=None, engine=None, out=None, log=None, command=None,
              connect_timeout=None, worker_timeout=None, progress=None):
    """Run the calibration ``spec`` (path or :class:`Spec`) once per seed; see the module doc.
    The timeouts [s] are the engine's (None: its defaults).  ``progress``: a Progress the
    caller owns (a cross-validation's, counting every fit), counted on and left open; each
    seed that converges early takes its unused budget off the bar's total (:func:`shrink`),
    so that the ETA follows."""
    from scipy.optimize import differential_evolution
    from orchestrator.studies.engine import using_engine
    from orchestrator.progress import Progress
    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    spec = spec if isinstance(spec, Spec) else load_spec(spec)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("calibrate: give at least one seed")
    d = len(spec.params)
    members = max(5, popsize * d)
    budget = members * (maxiter + 1)            # points of one seed at most
    bar = progress if progress is not None else Progress(len(seeds) * budget, "calibrate")
    out = Path(out) if out is not None else None
    t0 = time.perf_counter()
    results, evaluations = [], None
    try:
        with using_engine(engine, workers, scheduler, connect_timeout, worker_timeout) as eng:
            # connected first: a refused scheduler leaves no evaluations.csv behind
            evaluations = _Evaluations(out / "evaluations.csv" if out else None, spec)
            log(f"calibrate {Path(spec.path).name}: {d} parameters, {len(spec.constraints)} "
                f"constraints, population {members}, at most {maxiter} generations, seeds "
                f"{', '.join(map(str, seeds))}, on {eng.n_workers} workers")
            mapper = _Mapper(eng, evaluations, bar, spec)
            for seed in seeds:
                mapper.seed, mapper.generation, start = seed, 0, mapper.nfev

                def gen_done(intermediate_result):      # scipy reads this parameter name
                    bar.write(f"seed {mapper.seed} generation {mapper.generation}: best cost "
                              f"{intermediate_result.fun:.4f}")

                de = differential_evolution(_Cost(spec), [(0.0, 1.0)] * d, popsize=popsize,
                                            maxiter=maxiter, tol=tol, atol=atol, rng=seed,
                                            polish=False, updating="deferred", workers=mapper,
                                            init="sobol" if members & (members - 1) == 0
                                            else "latinhypercube", callback=gen_done)
                best = PointJob(spec).values(de.x)
                cost = float(de.fun)
                results.append(SeedResult(seed, best, cost, 1.0 - cost if cost <= 1.0 else math.nan,
                                          mapper.nfev - start, int(de.nit),
                                          bool(de.success), str(de.message)))
                shrink(bar, budget - (mapper.nfev - start))
                log(f"seed {seed}: cost {cost:.4f} after {de.nit} generations "
                    f"({'converged' if de.success else 'not converged: ' + str(de.message)})")
    finally:
        if evaluations is not None:
            evaluations.close()
        if progress is None:
            bar.close(complete=bool(results))
    best_seed = min(results, key=lambda r: r.cost)
    table = identifiability(spec, evaluations.rows)
    res = CalibrationResult(spec, results, best_seed.best, best_seed.rating, evaluations.rows,
                            table, [], out)
    if out is not None:
        res.files += write_outputs(res, command, time.perf_counter() - t0,
                                   dict(popsize=popsize, maxiter=maxiter, tol=tol, atol=atol))
    return res


def shrink(bar, n):
    """Take ``n`` units of work off a Progress's total (a seed that converged before
    ``maxiter`` generations will not run them), so that its ETA stays an estimate of what
    is left rather than of the worst case."""
    if n <= 0:
        return
    bar.total = max(bar.n, bar.total - n)
    if getattr(bar, "_bar", None) is not None:      # the tqdm bar on a terminal
        bar._bar.total = bar.total
        bar._bar.refresh()


# --- identifiability ----------------------------------------------------------------------------
def identifiability(spec, rows, near=NEAR_BEST):
    """The feasible points within ``near`` of the best rating: how many, and per parameter
    and per check (constraints, objective terms, predictions) the min, max and spread (max -
    min, and relative to the parameter's range), in SI.  A parameter whose near-best values
    span most of its range is one the data do not determine."""
    ok = [r for r in rows if int(r["feasible"]) and math.isfinite(float(r["rating"]))]
    if not ok:
        return {"n": 0, "best_rating": math.nan, "params": {}, "predictions": {}}
    best = max(float(r["rating"]) for r in ok)
    near_rows = [r for r in ok if float(r["rating"]) >= best - near]
    params = {}
    for p in spec.params:
        v = np.array([float(r[p.name]) for r in near_rows])
        lo, hi = p.bounds()
        span = (math.log10(v.max()) - math.log10(v.min())) if p.log else v.max() - v.min()
        params[p.name] = {"min": float(v.min()), "max": float(v.max()),
                          "share_of_range": float(span / (hi - lo))}
    preds = {}
    for c in spec.checks():
        v = np.array([_number(r.get(c.label)) for r in near_rows], dtype=float)
        v = v[np.isfinite(v)]
        if v.size:
            preds[c.label] = {"min": float(v.min()), "max": float(v.max())}
    return {"n": len(near_rows), "feasible": len(ok), "evaluated": len(rows),
            "best_rating": best, "near": near, "params": params, "predictions": preds}


def _number(x):
    """A cell of evaluations.csv (or a value in memory) as a float; empty or missing: nan."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def check_units(spec):
    """{check label: SI unit} of every check and {parameter name: SI unit} of every fitted
    parameter, from the scenarios' metrics and the FMUs' interface tables ("" when unknown)."""
    from types import SimpleNamespace
    from orchestrator.studies.study import units, variable_unit
    out = {}
    for c in spec.checks():
        if c.metric in DERIVED:
            out[c.label] = "1"
            continue
        try:
            u = units(SimpleNamespace(scenario=c.scenario, variant=c.variant, params=[]))
        except Exception:           # noqa: BLE001 -- a unit is shown if known, never required
            u = {}
        out[c.label] = u.get(c.metric, "")
    try:
        first = spec.objective.terms[0]
        system = scenario_of(first.scenario, first.variant).load_system()
        for p in spec.params:
            out[p.name] = variable_unit(system, p.name)
    except Exception:               # noqa: BLE001 -- an analytic scenario has no FMUs
        pass
    return out


def role(spec, c):
    """What the check ``c`` is in ``spec``: "constraint", "objective term", "prediction", or
    two of them ("constraint and objective term": one run's metric bounded and rated)."""
    roles = [name for name, checks in (("constraint", spec.constraints),
                                       ("objective term", spec.objective.terms),
                                       ("prediction", spec.predictions))
             if any(c.label == k.label for k in checks)]
    return " and ".join(roles) or "prediction"


def shown_value(value, unit, digits=4):
    """An SI value as a person reads it (rad -> deg, s -> ms: metrics.shown), ``digits``
    significant; nan -> "nan"."""
    from orchestrator.experiments.metrics import shown
    v, _ = shown(float(value), unit)
    return f"{v:.{digits}g}" if math.isfinite(v) else "nan"


def shown_unit(unit):
    """The unit :func:`shown_value` prints ("1" for a ratio or rating)."""
    from orchestrator.experiments.metrics import shown
    u = shown(1.0, unit)[1]
    return u.replace(".", " ") if u not in ("", "1") else "1"


def _bounds_text(c, unit):
    lo = "" if c.min is None else f">= {shown_value(c.min, unit)}"
    hi = "" if c.max is None else f"<= {shown_value(c.max, unit)}"
    return " and ".join(x for x in (lo, hi) if x)


def describe_objective(objective):
    """The objective in words, each term named by its run (scenario), base variant, metric."""
    names = [f"{t.metric} of {t.scenario}" + (f" (base variant {t.variant})" if t.variant else "")
             for t in objective.terms]
    if len(names) == 1:
        return names[0]
    rule = {"min": "the lowest of", "mean": "the mean of"}[objective.combine]
    return f"{rule} {', '.join(names)}"


RUNS_NOTE = ("Each run is the scenario named, with the variant named as its base (its system, "
             "inputs and parameter file) and each point's parameters set on top (the spec's "
             "fixed, fitted and tied values): a base variant such as `thesis-active` is the "
             "thesis' set-up of that run, not the thesis' neck.")
UNITS_NOTE = ("Angles in deg, times in ms; the csv files beside this one and evaluations.csv "
              "keep SI (rad, s).")


def identifiability_markdown(res, units=None):
    """identifiability.md: the seeds, the near-best parameter spread and the checks' spread,
    each check named by its run (scenario), base variant and metric, in deg and ms."""
    t, spec = res.table, res.spec
    units = check_units(spec) if units is None else units
    lines = [f"# Calibration {Path(spec.path).name}", "",
             f"{t.get('evaluated', 0)} points evaluated, {t.get('feasible', 0)} feasible; "
             f"best rating {t['best_rating']:.4f}; {t['n']} feasible points within "
             f"{NEAR_BEST} of it.  Rating: {describe_objective(spec.objective)}.", "",
             "| seed | rating | generations | runs | converged |", "|---|---|---|---|---|"]
    for s in res.seeds:
        lines.append(f"| {s.seed} | {s.rating:.4f} | {s.generations} | {s.nfev} | "
                     f"{'yes' if s.converged else 'no'} |")
    lines += ["", "| parameter | unit | range | near-best min | near-best max | share of range |",
              "|---|---|---|---|---|---|"]
    for p in spec.params:
        q = t["params"].get(p.name)
        if q:
            u = units.get(p.name, "")
            lines.append(f"| `{p.name}` | {shown_unit(u)} | {shown_value(p.low, u)}-"
                         f"{shown_value(p.high, u)}{' (log)' if p.log else ''} | "
                         f"{shown_value(q['min'], u)} | {shown_value(q['max'], u)} | "
                         f"{q['share_of_range']:.0%} |")
    lines += ["", RUNS_NOTE + " " + UNITS_NOTE, "",
              "| check | run (scenario) | base variant | metric | unit | near-best min | "
              "near-best max |", "|---|---|---|---|---|---|---|"]
    for c in spec.checks():
        q = t["predictions"].get(c.label)
        if not q:
            continue
        u = units.get(c.label, "")
        kind = role(spec, c)
        if kind.startswith("constraint"):
            unit = "" if shown_unit(u) == "1" else f" {shown_unit(u)}"
            bounds = f"constraint ({_bounds_text(c, u)}{unit})"
            kind = kind.replace("constraint", bounds, 1)
        stop = f" (run to {c.stop:g} s)" if c.stop else ""
        lines.append(f"| {kind} | {c.scenario} | {c.variant or '(none: the scenario itself)'} | "
                     f"{c.metric}{stop} | {shown_unit(u)} | {shown_value(q['min'], u)} | "
                     f"{shown_value(q['max'], u)} |")
    return "\n".join(lines) + "\n"


IDENTIFIABILITY_COLUMNS = {
    "kind": "parameter, constraint, objective term or prediction",
    "name": "parameter name, or the check's label SCENARIO[BASE VARIANT]:METRIC",
    "scenario": "the run's scenario (checks only)",
    "base_variant": "the scenario's variant the run starts from, the point's values set on top",
    "metric": "the scenario's metric (or one the calibration derives, calibration.DERIVED)",
    "unit": "SI unit of min, max, low and high (1: a ratio or rating)",
    "min": "smallest value among the feasible points within `near` of the best rating",
    "max": "largest value among them",
    "share_of_range": "parameters: (max - min) / (high - low), in log10 for a log range",
    "low": "parameters: the fitted range's low end; constraints: the lower bound",
    "high": "parameters: the fitted range's high end; constraints: the upper bound",
}


def write_identifiability_csv(res, path, units=None):
    """identifiability.csv: the tables of identifiability.md in SI (IDENTIFIABILITY_COLUMNS)."""
    t, spec = res.table, res.spec
    units = check_units(spec) if units is None else units
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, list(IDENTIFIABILITY_COLUMNS))
        w.writeheader()
        for p in spec.params:
            q = t["params"].get(p.name)
            if q:
                w.writerow({"kind": "parameter", "name": p.name, "unit": units.get(p.name, ""),
                            "min": q["min"], "max": q["max"],
                            "share_of_range": q["share_of_range"], "low": p.low, "high": p.high})
        for c in spec.checks():
            q = t["predictions"].get(c.label)
            if q:
                w.writerow({"kind": role(spec, c), "name": c.label, "scenario": c.scenario,
                            "base_variant": c.variant or "", "metric": c.metric,
                            "unit": units.get(c.label, ""), "min": q["min"], "max": q["max"],
                            "low": "" if c.min is None else c.min,
                            "high": "" if c.max is None else c.max})
    return path


def study_description(spec, seeds, settings):
    """study.json's "study": what was calibrated and how (also what a resumed
    cross-validation compares to reuse a finished fit)."""
    return dict(spec=spec.path, description=spec.description,
                params=[p.describe() for p in spec.params],
                fixed=spec.fixed, tied={k: v if isinstance(v, str) else list(v)
                                        for k, v in spec.tied.items()},
                swaps=spec.swaps, objective=spec.objective.describe(),
                combine=spec.objective.combine,
                constraints=[c.describe() for c in spec.constraints],
                predictions=[c.describe() for c in spec.predictions],
                seeds=list(seeds), **settings)


def write_outputs(res, command, wall, settings):
    """best.ssv, seeds.csv, identifiability.md, identifiability.png, study.json."""
    from orchestrator.cosim.ssp import write_ssv
    out = res.out
    out.mkdir(parents=True, exist_ok=True)
    files = [write_ssv(res.spec.point(res.best), out / "best.ssv", name="calibration")]
    with open(out / "seeds.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["seed", "cost", "rating", "nfev", "generations", "converged", "message"]
                   + [p.name for p in res.spec.params])
        for s in res.seeds:
            w.writerow([s.seed, s.cost, s.rating, s.nfev, s.generations, int(s.converged),
                        s.message] + [s.best[p.name] for p in res.spec.params])
    files.append(out / "seeds.csv")
    units = check_units(res.spec)
    (out / "identifiability.md").write_text(identifiability_markdown(res, units))
    files.append(out / "identifiability.md")
    files.append(write_identifiability_csv(res, out / "identifiability.csv", units))
    files.append(_plot(res, out / "identifiability.png"))
    files.append(out / "evaluations.csv")
    write_json(provenance(study_description(res.spec, [s.seed for s in res.seeds], settings),
                          command=command, runs=len(res.evaluations),
                          extra={"best": res.best, "rating": res.rating, "wall_s": wall,
                                 "identifiability": res.table, "units_si": units,
                                 "identifiability_csv_columns": IDENTIFIABILITY_COLUMNS}),
               out / "study.json")
    files.append(out / "study.json")
    return files


def _plot(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ok = [r for r in res.evaluations if int(r["feasible"])]
    fig, ax = plt.subplots(figsize=(7.0, 3.8))
    if ok:
        best = max(float(r["rating"]) for r in ok)
        for r in ok:
            rating = float(r["rating"])
            near = rating >= best - NEAR_BEST
            xs = range(len(res.spec.params))
            ys = []
            for p in res.spec.params:
                lo, hi = p.bounds()
                v = float(r[p.name])
                ys.append((math.log10(v) - lo) / (hi - lo) if p.log else (v - lo) / (hi - lo))
            ax.plot(xs, ys, color="C3" if near else "0.75", lw=1.2 if near else 0.5,
                    alpha=0.9 if near else 0.3, zorder=3 if near else 1)
    ax.set_xticks(range(len(res.spec.params)))
    ax.set_xticklabels([p.name.split(".", 1)[1] for p in res.spec.params], rotation=20,
                       fontsize=8)
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("position in the fitted range [0 = low, 1 = high]")
    ax.set_title(f"feasible parameter sets (grey); within {NEAR_BEST} of the best rating (red)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
