"""The fixed-step co-simulation master.

Algorithms (``algorithm``):

* ``gauss-seidel`` (default): components are stepped one after the other in
  the system's order; each reads the outputs its predecessors produced in
  this step (the newest values).  pythonfmu declares no output
  dependencies, so the order comes from the connection graph, or from the
  system's explicit order where the graph has a loop (closed loop: plant,
  delay, observer, controller).
* ``jacobi``: every component reads the outputs of the start of the step
  (all inputs are set before any component steps); the MADYMO/CNTRH3
  ordering of model-spec §6.

One step at time t_n = t0 + n·h: for each component, copy the connected
outputs and the stimuli of t_n into its input array, one fmi2SetReal, one
fmi2DoStep(t_n, h), one fmi2GetReal.  Everything is resolved to array
indices before the loop.
"""
from dataclasses import dataclass, field
import ctypes
import math
import time as _time

import numpy as np

from .components import ComponentError, FmiComponent, InProcessComponent

ALGORITHMS = ("gauss-seidel", "jacobi")
MODES = ("fmi", "inprocess")


class ConfigurationError(ValueError):
    """The system, its parameters, stimuli or swaps do not fit together."""


class SimulationError(RuntimeError):
    """A run stopped early.  ``time``, ``component``, ``reason``; ``result``
    holds everything recorded up to the failure."""

    def __init__(self, time, component, reason, result=None):
        super().__init__(f"run stopped at t = {time:.6g} s in component {component!r}: {reason}")
        self.time, self.component, self.reason, self.result = time, component, reason, result
        self.limit = None           # the recorded signal whose limits were crossed, if that


@dataclass
class Result:
    """Recorded signals: ``data`` is a numpy structured array with a ``time``
    field and one ``component.variable`` field per recorded signal."""

    data: np.ndarray
    steps: int
    wall_time: float
    error: SimulationError = None
    settings: dict = field(default_factory=dict)

    @property
    def names(self):
        return self.data.dtype.names

    def __getitem__(self, name):
        return self.data[name]

    def to_csv(self, path):
        names = self.names
        with open(path, "w") as f:
            f.write(",".join(names) + "\n")
            for row in self.data:
                f.write(",".join(repr(float(x)) for x in row) + "\n")


def gauss_seidel_order(system):
    """The system's explicit order, or a topological order of the connection graph."""
    names = list(system.components)
    if system.order:
        if sorted(system.order) != sorted(names):
            raise ConfigurationError(f"system {system.name}: order {system.order} must list every "
                                     f"component exactly once: {names}")
        return list(system.order)
    deps = {n: {c.start for c in system.connections if c.end == n and c.start != n} for n in names}
    order = []
    while deps:
        ready = [n for n in names if n in deps and not deps[n]]
        if not ready:
            raise ConfigurationError(f"system {system.name}: components {sorted(deps)} form a loop; "
                                     "state a Gauss-Seidel order in the system annotation")
        for n in ready:
            order.append(n)
            del deps[n]
        for d in deps.values():
            d.difference_update(ready)
    return order


def check_wiring(system, components, stimuli, parameters):
    """Every connection, stimulus and parameter against the components' interfaces.

    Raises one ConfigurationError listing every problem.
    """
    problems = []

    def need(comp, var, causalities, what):
        c = components.get(comp)
        if c is None:
            problems.append(f"{what}: no component {comp!r} in system {system.name}")
            return
        if var not in c.variables:
            problems.append(f"{what}: {comp} ({c.path.name}) has no variable {var!r}")
            return
        _, causality, typ = c.variables[var]
        if causality not in causalities:
            problems.append(f"{what}: {comp}.{var} is {causality}, expected {'/'.join(causalities)}")
        elif what.startswith(("connection", "stimulus")) and typ != "Real":
            problems.append(f"{what}: {comp}.{var} is {typ}, expected Real")

    for con in system.connections:
        need(con.start, con.start_connector, ("output",), f"connection {con}")
        need(con.end, con.end_connector, ("input",), f"connection {con}")
    connected = {(c.end, c.end_connector) for c in system.connections}
    for target in stimuli:
        comp, _, var = target.partition(".")
        need(comp, var, ("input",), f"stimulus {target}")
        if (comp, var) in connected:
            problems.append(f"stimulus {target}: that input is already connected")
    for comp, values in parameters.items():
        for var in values:
            need(comp, var, ("parameter", "input"), f"parameter {comp}.{var}")
    if problems:
        raise ConfigurationError("the system does not fit its components:\n  " + "\n  ".join(problems))


def simulate(system, stop, step=5e-5, *, algorithm=None, mode="fmi", stimuli=None,
             parameters=None, swaps=None, record=None, record_interval=1e-3, start=0.0,
             limits=None, progress=None):
    """Co-simulate ``system`` (an :class:`ssp.System`) from ``start`` to ``stop`` [s].

    ``stimuli``: {"comp.input": (Table, column)} applied at every step;
    ``parameters``: {"comp": {"var": value}} on top of the system's bindings;
    ``swaps``: {"comp": fmu_path}; ``record``: ["comp.var", ...] (default:
    every connected output); ``limits``: {"comp.var": (lo, hi)}, checked at
    every recorded instant (divergence); ``progress(n, N, elapsed_s)`` is
    called every 2000 steps.

    Returns a :class:`Result`; raises :class:`SimulationError` (with the
    partial result) when a component fails or a limit is crossed.
    """
    algorithm = algorithm or system.algorithm
    if algorithm not in ALGORITHMS:
        raise ConfigurationError(f"algorithm {algorithm!r}: expected one of {list(ALGORITHMS)}")
    if mode not in MODES:
        raise ConfigurationError(f"mode {mode!r}: expected one of {list(MODES)}")
    if not (step > 0 and math.isfinite(step)):
        raise ConfigurationError(f"step = {step!r} s: expected a finite value > 0")
    if not stop > start:
        raise ConfigurationError(f"stop = {stop!r} s: expected a value > start = {start!r} s")
    stimuli = dict(stimuli or {})
    swaps = dict(swaps or {})
    for comp in swaps:
        if comp not in system.components:
            raise ConfigurationError(f"--swap {comp}=...: no component {comp!r} in system "
                                     f"{system.name} (components: {list(system.components)})")
    values = {n: dict(c.parameters) for n, c in system.components.items()}
    for comp, vals in (parameters or {}).items():
        if comp not in values:
            raise ConfigurationError(f"parameter {comp}.{next(iter(vals), '?')}: no component "
                                     f"{comp!r} in system {system.name}")
        values[comp].update(vals)
    order = gauss_seidel_order(system)
    n_steps = int(round((stop - start) / step))
    if abs(start + n_steps * step - stop) > 1e-9 * max(1.0, abs(stop)):
        raise ConfigurationError(f"stop - start = {stop - start!r} s is not a multiple of the "
                                 f"step {step!r} s")
    Adapter = FmiComponent if mode == "fmi" else InProcessComponent
    comps = {}
    try:
        for name in order:
            comps[name] = Adapter(name, swaps.get(name, system.components[name].source))
        check_wiring(system, comps, stimuli, values)
        return _run(system, comps, order, algorithm, values, stimuli, record, record_interval,
                    start, stop, step, n_steps, limits or {}, progress, mode)
    except ComponentError as err:
        raise ConfigurationError(str(err)) from None
    finally:
        for c in comps.values():
            c.close()


def _run(system, comps, order, algorithm, values, stimuli, record, record_interval,
         start, stop, step, n_steps, limits, progress, mode):
    # --- resolve every signal to (array, index) before the loop -------------
    inputs = {n: [] for n in order}     # per component: list of input names
    outputs = {n: [] for n in order}
    for con in system.connections:
        if con.end_connector not in inputs[con.end]:
            inputs[con.end].append(con.end_connector)
        if con.start_connector not in outputs[con.start]:
            outputs[con.start].append(con.start_connector)
    for target in stimuli:
        comp, _, var = target.partition(".")
        inputs[comp].append(var)
    if record is None:
        record = [f"{c}.{v}" for c in order for v in outputs[c]]
    # outputs only recorded are read at the recording instants, not every step
    recorded = {n: [] for n in order}
    for name in record:
        comp, _, var = name.partition(".")
        if comp not in comps or var not in comps[comp].variables:
            raise ConfigurationError(f"record {name!r}: no such variable in system {system.name}")
        if comps[comp].variables[var][1] == "output" and var not in outputs[comp]:
            if var not in recorded[comp]:
                recorded[comp].append(var)
        elif comps[comp].variables[var][1] == "input" and var not in inputs[comp]:
            raise ConfigurationError(f"record {name!r}: an input that is neither connected nor "
                                     "stimulated has no signal to record")
        elif comps[comp].variables[var][1] not in ("input", "output"):
            raise ConfigurationError(f"record {name!r}: only inputs and outputs can be recorded")
    for name in limits:
        if name not in record:
            raise ConfigurationError(f"limit on {name!r}: the variable must also be recorded")

    arrays = {}
    for n in order:
        c = comps[n]
        vrs_in = (ctypes.c_uint * len(inputs[n]))(*[c.variables[v][0] for v in inputs[n]])
        vrs_out = (ctypes.c_uint * len(outputs[n]))(*[c.variables[v][0] for v in outputs[n]])
        arrays[n] = (vrs_in, (ctypes.c_double * len(inputs[n]))(),
                     vrs_out, (ctypes.c_double * len(outputs[n]))())
    rec_arrays, rec_getters = {}, []
    for n in order:
        if recorded[n]:
            c = comps[n]
            vrs = (ctypes.c_uint * len(recorded[n]))(*[c.variables[v][0] for v in recorded[n]])
            vals = (ctypes.c_double * len(recorded[n]))()
            rec_arrays[n] = vals
            rec_getters.append((n, c.bind((ctypes.c_uint * 0)(), (ctypes.c_double * 0)(), vrs, vals)[2]))
    times = [start + k * step for k in range(n_steps + 1)]
    plan = []
    for n in order:
        vrs_in, in_vals, vrs_out, out_vals = arrays[n]
        links = []
        for con in system.connections:
            if con.end == n:
                links.append((inputs[n].index(con.end_connector),
                              arrays[con.start][3], outputs[con.start].index(con.start_connector)))
        stims = []
        for target, (table, column) in stimuli.items():
            comp, _, var = target.partition(".")
            if comp == n:
                stims.append((inputs[n].index(var), [table.value(column, t) for t in times]))
        set_inputs, do_step, get_outputs = comps[n].bind(vrs_in, in_vals, vrs_out, out_vals)
        plan.append((n, in_vals, links, stims, set_inputs, do_step, get_outputs))
    sources = []
    for name in record:
        comp, _, var = name.partition(".")
        if var in outputs[comp]:
            sources.append((arrays[comp][3], outputs[comp].index(var)))
        elif var in recorded[comp]:
            sources.append((rec_arrays[comp], recorded[comp].index(var)))
        else:
            sources.append((arrays[comp][1], inputs[comp].index(var)))
    limit_checks = [(record.index(name), lo, hi, name) for name, (lo, hi) in limits.items()]

    decim = max(1, int(round(record_interval / step)))
    rows = n_steps // decim + 1 + (1 if n_steps % decim else 0)
    buf = np.empty((rows, len(record) + 1))
    filled = 0
    settings = dict(system=system.name, algorithm=algorithm, mode=mode, step=step, start=start,
                    stop=stop, order=order)
    t_wall = _time.perf_counter()

    def result(error=None):
        return Result(_structured(buf[:filled], record), n_steps if error is None else int(round((error.time - start) / step)),
                      _time.perf_counter() - t_wall, error, settings)

    def fail(t, comp, reason):
        err = SimulationError(t, comp, reason)
        err.result = result(err)
        return err

    def limit_crossed(t, name, v, lo, hi):
        err = fail(t, name.partition(".")[0], f"{name} = {v!r} outside the limits [{lo}, {hi}]")
        err.limit = name
        return err

    def write_row(t):
        nonlocal filled
        for n, get in rec_getters:
            if get() > 1:
                raise fail(t, n, f"reading recorded outputs: {comps[n].last_message()}")
        row = buf[filled]
        row[0] = t
        for j, (arr, k) in enumerate(sources, 1):
            row[j] = arr[k]
        filled += 1
        for j, lo, hi, name in limit_checks:
            v = row[j + 1]
            if not lo <= v <= hi:
                raise limit_crossed(t, name, v, lo, hi)
        if not np.isfinite(row).all():
            bad = [record[j - 1] for j in range(1, len(row)) if not math.isfinite(row[j])]
            raise fail(t, bad[0].partition(".")[0], f"non-finite values in {bad}")

    # --- initialisation ----------------------------------------------------------
    for n in order:
        c = comps[n]
        c.setup(start, stop)
    for n in order:
        comps[n].enter_init()
    for n in order:
        comps[n].set_values(values[n])      # a ComponentError: ConfigurationError in simulate()
    for n, in_vals, links, stims, set_inputs, do_step, get_outputs in plan:
        get_outputs()       # start values of the outputs
    for n, in_vals, links, stims, set_inputs, do_step, get_outputs in plan:
        for i, arr, k in links:
            in_vals[i] = arr[k]
        for i, col in stims:
            in_vals[i] = col[0]
        if set_inputs() > 1:
            raise fail(start, n, f"setting inputs at initialisation: {comps[n].last_message()}")
        try:
            comps[n].exit_init()
        except ComponentError as err:
            raise fail(start, n, str(err)) from None
        get_outputs()
    write_row(start)

    # --- the loop ------------------------------------------------------------------
    report_every = 2000
    jacobi = algorithm == "jacobi"
    k = 0
    try:
        for k in range(n_steps):
            t = times[k]
            if jacobi:
                for n, in_vals, links, stims, set_inputs, do_step, get_outputs in plan:
                    for i, arr, j in links:
                        in_vals[i] = arr[j]
                    for i, col in stims:
                        in_vals[i] = col[k]
            for n, in_vals, links, stims, set_inputs, do_step, get_outputs in plan:
                if not jacobi:
                    for i, arr, j in links:
                        in_vals[i] = arr[j]
                    for i, col in stims:
                        in_vals[i] = col[k]
                status = set_inputs()
                if status <= 1:
                    status = do_step(t, step)
                if status <= 1:
                    status = get_outputs()
                if status > 1:
                    raise fail(t, n, f"fmi2 status {status}: "
                                     f"{comps[n].last_message() or 'no message from the FMU'}")
            if (k + 1) % decim == 0 or k + 1 == n_steps:
                write_row(times[k + 1])
            if progress is not None and (k + 1) % report_every == 0:
                progress(k + 1, n_steps, _time.perf_counter() - t_wall)
    except KeyboardInterrupt:
        raise fail(times[k], "master", "interrupted by the user") from None
    return result()


def _structured(block, record):
    dtype = [("time", "f8")] + [(name, "f8") for name in record]
    out = np.empty(len(block), dtype=dtype)
    for j, (name, _) in enumerate(dtype):
        out[name] = block[:, j]
    return out
