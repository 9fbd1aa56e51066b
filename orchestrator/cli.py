"""The ``headneck`` command line.

Exit codes: 0 done; 1 bad input (a scenario, file, parameter or output place that
cannot be used) or a run that stopped early; 2 bad usage (the command line itself:
unknown option, missing or malformed value); 3 internal error (a bug: ``--debug``
shows the traceback); 130 interrupted (Ctrl-C), 143 terminated (SIGTERM) outside a run
(a run stops early instead, exit 1, keeping what it recorded).  Every error is one line on stderr; the
mapping from exceptions to codes is in :func:`call`.
"""
import argparse
import math
import os
from pathlib import Path
import sys
import tempfile
import traceback

from orchestrator.errors import HeadneckError, UsageError

EPILOG = """examples:
  headneck build                       build every FMU into fmus/
  headneck list                        list the scenarios
  headneck run step --out out/step     closed-loop 0.5 rad step: CSV, PNG, metrics
  headneck run step --set observer.K2=320 --algorithm jacobi
  headneck run step --swap controller=path/to/Other.fmu
"""


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help with every option's default (unless its help already states it)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default in (None, False, argparse.SUPPRESS)
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)"


# --- validation of command-line values -------------------------------------------------------
def positive_time(text):
    """argparse type: a finite time > 0 [s] (a bad one is a usage error, exit 2)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite time > 0 [s]")
    return value


def positive_count(text):
    """argparse type: an integer >= 1 (processes, workers, repeats)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number >= 1")
    return value


MAX_SAMPLES = 10**6      # a study's --samples: more is a typo (and would not fit in memory)


def sample_count(text):
    """argparse type: --samples, a whole number from 1 to MAX_SAMPLES (checked before
    anything is allocated)."""
    value = positive_count(text)
    if value > MAX_SAMPLES:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number from 1 to "
                                         f"{MAX_SAMPLES}")
    return value


MAX_SEED = 2**32 - 1     # numpy's and SALib's seeds: 0 to 2**32 - 1


def seed_number(text):
    """argparse type: --seed, a whole number from 0 to 2**32 - 1 (what numpy's random
    generators accept; a negative one failed inside SALib with no option named)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number from 0 to "
                                         f"{MAX_SEED}")
    return value


def scheduler_address(text):
    """argparse type: a dask scheduler address (tcp://HOST:PORT or HOST:PORT; another
    protocol's address, e.g. tls://HOST:PORT, is left to dask); an empty text, a tcp
    address without a port or a port outside 1-65535 is a usage error."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected an address such as "
                                         "tcp://host:8786")
    scheme, sep, rest = text.rpartition("://")
    host, colon, port = rest.rpartition(":")
    if (not sep or scheme in ("tcp", "tls")) and not (colon and host):
        raise argparse.ArgumentTypeError(f"{text!r}: no port; expected tcp://HOST:PORT "
                                         "(e.g. tcp://127.0.0.1:8786)")
    if colon and host and not port.isdigit() and "/" not in port:
        raise argparse.ArgumentTypeError(f"{text!r}: port {port!r} is not a number; expected "
                                         "tcp://HOST:PORT with a port from 1 to 65535")
    if colon and port.isdigit() and not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: port {port}: expected a port from 1 "
                                         "to 65535")
    return text


def revision(text):
    """argparse type: bench --against, a git revision (non-empty; bench checks that it
    names a commit)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected a git revision such as main, "
                                         "HEAD~3 or a commit hash")
    return text


_MADE = []      # output folders this command made, deepest first (see _remove_empty_made)


def _remove_empty_made():
    """Remove the output folders this command made and left empty (it failed before writing
    a file: a refused value leaves no empty folder behind); folders holding anything stay."""
    while _MADE:
        try:
            _MADE.pop(0).rmdir()
        except OSError:
            pass


def _folder_problem(path):
    """Why ``path`` cannot be (made) a folder headneck writes into, or None.  A real
    write probes it: permissions, read-only mounts and /proc only show then."""
    if path.exists() and not path.is_dir():
        return "exists and is not a folder"
    try:
        made = [p for p in (path, *path.parents) if not p.exists()]
        path.mkdir(parents=True, exist_ok=True)
        _MADE.extend(made)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        return f"cannot be written ({err.strerror or err})"
    return None


def output_folder(path, option="--out"):
    """The output folder ``path``, created if needed; HeadneckError if it cannot be used."""
    path = Path(path)
    problem = _folder_problem(path)
    if problem:
        raise HeadneckError(f"{option} {path}: {problem}; expected a folder for the output files")
    return path


def output_file(path, option="--out", suffix=".ssp"):
    """The output file ``path`` (its folder created if needed); an existing file will be
    replaced.  HeadneckError if it cannot be written."""
    path = Path(path)
    if path.suffix != suffix:
        raise HeadneckError(f"{option} {path}: expected a file name ending in {suffix} "
                            f"(`headneck run` recognises archives by it)")
    if path.is_dir():
        raise HeadneckError(f"{option} {path}: is a folder (expected a file name)")
    problem = _folder_problem(path.parent)
    if problem:
        raise HeadneckError(f"{option} {path}: its folder {path.parent} {problem}")
    return path


def _pairs(items, what):
    out = {}
    for item in items or []:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise UsageError(f"{what} {item!r}: expected NAME=VALUE")
        out[key] = value
    return out


def _system_of(args):
    """The system the run of ``args.scenario`` (``--variant``) uses, or None where it is
    not known here (an exported archive, a scenario that does not load: its own error
    comes later)."""
    from orchestrator.experiments.scenario import load, match_variant
    if Path(args.scenario).suffix == ".ssp":
        return None
    try:
        scn = load(args.scenario, stimuli=False)
        if getattr(args, "variant", None):
            scn = scn.variant(match_variant(scn, args.variant))
        return scn.load_system()
    except (HeadneckError, ValueError, OSError):
        return None


def _overrides(args, command):
    """The parameter file's values (--param-file), then --set on top.  One file serves the
    whole closed-loop family (as a scenario's ``parameter_file`` does): entries for a
    family component the run's system lacks (``observer.*`` in a passive run) are skipped."""
    out = {}
    if getattr(args, "param_file", None):
        from orchestrator.cosim.ssp import read_ssv
        from orchestrator.experiments.scenario import file_parameters
        system = _system_of(args)
        try:
            out.update(read_ssv(args.param_file) if system is None else
                       file_parameters(args.param_file, system, where="--param-file",
                                       check=not getattr(args, "swap", None)))
        except ValueError as err:
            text = str(err)
            raise SystemExit(f"headneck {command}: "
                             + (text if text.startswith("--param-file") else f"--param-file {text}"))
    from orchestrator.experiments.scenario import parse_value
    out.update({k: parse_value(v) for k, v in _pairs(getattr(args, "set", None), "--set").items()})
    return out


def cmd_build(args):
    from orchestrator import build
    build.build_all(force=args.force)


def cmd_list(args):
    from orchestrator.experiments.scenario import available, load
    scns = available()
    width = max(map(len, scns)) if scns else 0
    for name, desc in scns.items():
        print(f"{name:<{width}}  {desc}")
        labels = [v["label"] for v in load(name, stimuli=False).variants]
        if labels:
            print(f"{'':<{width}}  --variant " + " | ".join(f'"{lab}"' for lab in labels))


def _variant(args, command):
    """(scenario, parameter files) of ``args.scenario`` with ``--variant`` (matched by
    scenario.match_variant) and ``--param-file``, in the order they apply."""
    files = []
    scenario = args.scenario
    if getattr(args, "variant", None):
        from orchestrator.experiments.scenario import load, match_variant
        base = load(args.scenario)
        label = match_variant(base, args.variant)
        scenario = base.variant(label)
        v = next(v for v in base.variants if v["label"] == label)
        if "parameter_file" in v:
            files.append((base.path.parent if base.path else Path.cwd()) / v["parameter_file"])
    if getattr(args, "param_file", None):
        files.append(Path(args.param_file))
    return scenario, files


def _family_note(args, command, doing):
    """Say on stderr that ``args.scenario``, a family, is taken as its base run for want of
    ``--variant`` (``doing``: "exporting", "running"); returns the loaded family or None."""
    from orchestrator.experiments.scenario import load
    family = load(args.scenario, stimuli=False)
    if not family.variants:
        return None
    if args.variant is None:
        print(f"headneck {command}: {args.scenario} is a family; {doing} its base run "
              f"(--variant LABEL {command}s one variant; labels: "
              + ", ".join(f'"{v["label"]}"' for v in family.variants) + ")", file=sys.stderr)
    return family


def _match_variant_option(args):
    """Replace ``args.variant`` by the label it matches (scenario.match_variant)."""
    if args.variant:
        from orchestrator.experiments.scenario import load, match_variant
        args.variant = match_variant(load(args.scenario, stimuli=False), args.variant)


def iso_default(option):
    """The default of an option of the iso18571 metric (its function's own)."""
    import inspect
    from orchestrator.experiments.metrics import iso18571
    return inspect.signature(iso18571).parameters[option].default


def print_metrics(metrics, notes=None):
    """Print a run's metrics as the thesis and the volunteer data quote them (deg, ms; an
    ISO/TS 18571 rating with its grade); the files keep SI units.  ``notes``: {name: text}
    shown in parentheses after a metric's value."""
    from orchestrator.experiments.metrics import shown
    from orchestrator.experiments.validation import grade
    for name, value, unit, spec in metrics:
        thesis = f"   [thesis: {spec['thesis']}]" if "thesis" in spec else ""
        if notes and name in notes:
            thesis = f"   ({notes[name]})" + thesis
        if spec.get("kind") == "iso18571":
            # which rating over which window: a fit's rating (its own window, in model
            # time) of the same curve is another number
            opts = spec.get("options", {})
            t0, t1 = opts.get("window", iso_default("window"))
            print(f"  {name:<24} {value:10.3f}   ISO/TS 18571 {opts.get('part', iso_default('part'))} "
                  f"rating over data time {t0 * 1e3:g}-{t1 * 1e3:g} ms, {grade(value)}{thesis}")
            continue
        v, u = shown(value, unit)
        print(f"  {name:<24} {v:10.4g} {u}{thesis}")


def cmd_run(args):
    from orchestrator.experiments import runner

    overrides = _overrides(args, "run")
    from orchestrator.build import built_fmu
    swaps = {comp: built_fmu(fmu, f"--swap {comp}={fmu}")       # a path or a built FMU's name
             for comp, fmu in _pairs(args.swap, "--swap").items()}
    out = output_folder(args.out or f"out/{Path(args.scenario).stem}")
    # an archive's tables (volunteer references of its metrics and its figure) live in its
    # extracted folder: everything that reads them runs inside this block
    with runner.opened(args.scenario) as opened:
        _run_and_report(args, opened, overrides, swaps, out)


def _run_and_report(args, opened, overrides, swaps, out):
    """Run ``opened`` (a scenario name or path, or an archive's Scenario), write its
    figure and print its metrics and verdicts (cmd_run)."""
    from orchestrator.experiments import runner
    from orchestrator.cosim.master import ConfigurationError, SimulationError
    from orchestrator.experiments import verdicts
    from orchestrator.experiments.plotting import family_run_title, plot_scenario
    from orchestrator.experiments.scenario import load, match_variant
    from orchestrator.progress import Progress
    progress = Progress(1, args.scenario, unit="step", delay=2.0)
    failed = title = None
    try:
        if isinstance(opened, runner.Scenario):     # an archive: one run, no variants
            if args.variant:
                raise HeadneckError(f"--variant {args.variant!r}: {args.scenario} is an archive "
                                    "and holds one run (export the variant: headneck export "
                                    "SCENARIO --variant LABEL)")
            scenario, files = opened, ([Path(args.param_file)] if args.param_file else [])
            if args.fmi is None and args.mode == "fmi":     # its FMUs' standard
                args.fmi = runner.archive_fmi(opened)
        else:
            scenario, files = _variant(args, "run")
            family = _family_note(args, "run", "running")
            if family is not None:          # one run: not the family's description
                label = match_variant(family, args.variant) if args.variant else None
                title = family_run_title(family, label)
        outcome = runner.run(scenario, stop=args.stop, step=args.step,
                             algorithm=args.algorithm, mode=args.mode, overrides=overrides,
                             swaps=swaps, stimuli_via=args.stimuli, progress=progress, out=out,
                             parameter_files=files, add_record=args.record or (),
                             record_interval=args.record_interval, fmi=args.fmi)
        result, scn = outcome.result, outcome.scenario
    except (ConfigurationError, ValueError):
        progress.done()
        raise
    except SimulationError as err:
        progress.done()
        failed, result = err, err.result
        scn = err.scenario
        if result is None or not len(result.data):    # refused at initialisation: no files
            raise SystemExit(f"headneck run: {failed} (nothing recorded, no files written)")
    progress.done()
    plot_scenario(scn, {"": result}, out / "results.png", title=title)
    print(f"wrote {out / 'results.csv'} ({len(result.data)} rows) and {out / 'results.png'}")
    if failed is not None:
        raise SystemExit(f"headneck run: {failed} (recorded up to there: {out / 'results.csv'})")
    print(f"{result.steps} steps of {scn.step:g} s in {result.wall_time:.2f} s "
          f"({result.wall_time / scn.stop:.2f} s per simulated second)")
    # the scenario file's stop: --stop may end the run before a metric's window does
    own_stop = (scenario if isinstance(scenario, runner.Scenario) else
                load(scenario, stimuli=False)).stop
    short = verdicts.not_reached(scn, outcome.metrics, scn.stop, own_stop)
    print_metrics(outcome.metrics, {name: f"its window ends at {verdicts.shown_time(scn, end)}, "
                                          "after the run" for name, end in short.items()})
    for v in verdicts.single_run(scn, outcome.metrics, scn.stop, own_stop):
        print(f"  thesis: {v.claim['text']} -> {v.outcome} ({v.detail})")


def cmd_export(args):
    from orchestrator.export import export
    overrides = _overrides(args, "export")
    out = output_file(args.out)
    _family_note(args, "export", "exporting")
    # export writes beside the target and renames when complete: an existing archive is
    # replaced only by a finished one, and a failed write names the target
    export(args.scenario, out, overrides, args.variant, fmi=args.fmi)
    print(f"wrote {out}" + (f" (variant {args.variant!r})" if args.variant is not None else ""))


REPORT_WORKERS = 4     # the report's local cluster: at most this many workers by default


def cmd_report(args):
    """The report on an engine built here (experiments import nothing of the studies)."""
    from orchestrator.experiments import report
    from orchestrator.studies.engine import EngineError, using_engine
    out = output_folder(args.out)
    workers = args.processes or min(os.cpu_count() or 1, REPORT_WORKERS)
    try:
        with using_engine(workers=workers, scheduler=args.scheduler, **_timeouts(args)) as eng:
            report.main(out, eng)
    except EngineError as err:
        raise SystemExit(f"headneck report: {err}")


def cmd_params(args):
    from orchestrator import params
    rows = params.table(args.system, args.component)
    sys.stdout.write(params.to_csv(rows) if args.format == "csv" else params.to_markdown(rows))


def cmd_animate(args):
    from orchestrator.experiments import animate
    path = animate.animate(args.run_dir, args.out, fps=args.fps, speed=args.speed,
                           start=args.start, stop=args.stop)
    print(f"wrote {path}")


def cmd_opensim(args):
    from orchestrator.experiments import opensim_export
    osim, mot, m = opensim_export.export(args.run_dir, args.out, name=args.name)
    kind = "two-pivot: head joint at the upper pivot" if m.two_pivot else \
        "one-pivot: head welded to the neck"
    print(f"wrote {osim} (thorax, neck, head; {kind})")
    print(f"wrote {mot} ({len(m.time)} rows, t = {m.time[0]:g}-{m.time[-1]:g} s, "
          "angles in deg, + flexion)")
    for name in m.names:        # rotations in deg, translations in m (the .mot's units)
        v = m.values[name]
        unit = "m" if name in opensim_export.TRANSLATIONS else "deg"
        print(f"  {name:<15} {v.min():8.3f} to {v.max():8.3f} {unit:<4} from {m.sources[name]}")


def cmd_bench(args):
    from orchestrator import bench
    bench.main(repeats=args.repeats, stop=args.stop, against_rev=args.against)


RECORD_HELP = ("also record this output or input, e.g. plant.head_cg_ax (repeatable; "
               "added to the scenario's list, with its unit in results.json)")
PARAM_FILE_HELP = ("SSP parameter file (.ssv, e.g. a fit's best.ssv) applied on top of the "
                   "scenario's parameters, below --set")


# --- studies: sweep and fit (orchestrator.study, orchestrator.fit) -------------------
def _timeout_options(p):
    p.add_argument("--connect-timeout", type=positive_time, metavar="S", default=20.0,
                   help="seconds to reach --scheduler (a refused connection fails at once)")
    p.add_argument("--worker-timeout", type=positive_time, metavar="S", default=60.0,
                   help="seconds for a first worker to join the cluster")


def _timeouts(args):
    return dict(connect_timeout=args.connect_timeout, worker_timeout=args.worker_timeout)


def _engine_options(p):
    p.add_argument("--workers", type=positive_count, metavar="N",
                   help="worker processes of the local dask cluster (default: the cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", type=scheduler_address,
                   help="use an existing dask cluster, e.g. tcp://host:8786 (see README)")
    p.add_argument("--mode", choices=("inprocess", "fmi"), default="inprocess",
                   help="inprocess: slave classes (default, bit-identical); fmi: through the FMUs")
    p.add_argument("--variant", help="study one variant of a scenario family")
    p.add_argument("--record", action="append", metavar="C.V", help=RECORD_HELP)
    p.add_argument("--stop", type=positive_time, help="stop time [s] (default: the scenario's)")
    p.add_argument("--set", action="append", metavar="C.P=V",
                   help="fix a parameter for every run (repeatable)")
    p.add_argument("--param-file", metavar="FILE.ssv", help=PARAM_FILE_HELP)
    _timeout_options(p)
    p.add_argument("--seed", type=seed_number, default=0,
                   help="random seed, 0 to 2**32 - 1 (default 0)")
    p.add_argument("--out", required=True, help="output folder")


def _params(texts):
    from orchestrator.studies.study import parse_param
    try:
        params = [parse_param(t) for t in texts or []]
    except ValueError as err:
        raise UsageError(str(err)) from None
    names = [p.name for p in params]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UsageError(f"--param {twice[0]} is given {names.count(twice[0])} times; "
                         "expected each parameter once")
    return params


def print_sensitivity(rows, units):
    """The sensitivity indices as people read them: Sobol S1/ST are shares of a metric's
    variance [-]; Morris mu*, mu and sigma are the metric's change over each parameter's
    whole range, in its unit as shown (deg, ms: ``metrics.shown``; sensitivity.csv keeps SI)."""
    from orchestrator.studies.study import shown_scale
    if not rows:
        return
    sobol = "S1" in rows[0]
    print("  Sobol indices: share of each metric's variance [-]" if sobol else
          "  Morris: change of each metric over a parameter's whole range, in the metric's unit")
    for r in rows:
        unit, scale = (None, 1.0) if sobol else shown_scale(r["metric"], units)
        name = f"{r['metric']} [{unit}]" if unit not in (None, "", "1") else r["metric"]
        keys = [k for k in r if k not in ("metric", "parameter")]
        print(f"  {name:<26} {r['parameter']:<22} " +
              "  ".join(f"{k} {r[k] * scale:8.3g}" for k in keys))


def cmd_sweep(args):
    from orchestrator.studies import study
    out = output_folder(args.out)           # before any run: a bad --out loses nothing
    _match_variant_option(args)
    spec = study.Study(args.scenario, _params(args.param), method=args.method,
                       samples=args.samples, seed=args.seed, metrics=args.metric,
                       variant=args.variant, mode=args.mode, stop=args.stop,
                       base=_overrides(args, "sweep"), record=args.record)
    res = study.sweep(spec, out, workers=args.workers, scheduler=args.scheduler,
                      resume=args.resume or args.resume_any, resume_any=args.resume_any,
                      connect_timeout=args.connect_timeout, worker_timeout=args.worker_timeout)
    counts = {s: sum(r["status"] == s for r in res.rows) for s in study.STATUSES}
    print(f"{len(res.rows)} runs: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n))
    print_sensitivity(res.sensitivity, study.units(spec) if res.sensitivity else {})
    for f in res.files:
        print(f"wrote {f}")
    if res.rows and not counts["ok"]:
        first = next(r for r in res.rows if r["status"] != "ok")
        raise HeadneckError(f"no run succeeded; run {first['run']} ({first['status']}): "
                            f"{first['message']} (every row: {out / 'runs.csv'})")


def cmd_fit(args):
    from orchestrator.studies import fit
    out = output_folder(args.out)           # before the search: a bad --out loses nothing
    _match_variant_option(args)
    res = fit.fit(args.scenario, _params(args.param), args.target, args.signal,
                  variant=args.variant, time_offset=args.time_offset, window=args.window,
                  objective=args.objective, seed=args.seed, popsize=args.popsize,
                  maxiter=args.maxiter, workers=args.workers, scheduler=args.scheduler,
                  mode=args.mode, stop=args.stop, base=_overrides(args, "fit"),
                  out=str(out), force=args.force, connect_timeout=args.connect_timeout,
                  worker_timeout=args.worker_timeout, record=args.record or ())
    print(res.summary())
    near = {b[0]: b for b in res.at_bounds or []}
    for name, value in res.best.items():
        flag = ""
        if name in near:
            _, _, bound, side = near[name]
            flag = (f"   AT THE {side.upper()} BOUND (within 1 % of the range from {bound:g}): "
                    "the optimum may lie outside; widen the range if the bound is not physical")
        print(f"  {name} = {value:.6g}{flag}")
    for f in res.files:
        print(f"wrote {f}")


def add_study_commands(sub):
    p = sub.add_parser("sweep", help="parameter study on dask: grid, LHS, Sobol or Morris "
                       "sampling (SALib), runs.csv, sensitivity.csv, plots")
    p.add_argument("scenario", help="scenario name or .toml file")
    p.add_argument("--param", action="append", required=True, metavar="C.P=LOW:HIGH[:log]",
                   help="a studied parameter: a range, or C.P=v1,v2,... (repeatable)")
    p.add_argument("--method", choices=("grid", "lhs", "sobol", "morris"), default="lhs",
                   help="sampling: grid (every combination), lhs (Latin hypercube), sobol "
                   "(Saltelli; indices need N >= 64), morris (screening; N >= 10)")
    p.add_argument("--samples", type=sample_count, default=16, metavar="N",
                   help="lhs: runs; grid: runs at most, split over the ranges (each of D "
                   "ranges gets floor(N^(1/D)) levels, at least 2; explicit values count as "
                   "given); sobol: base size, N(2D+2) runs; morris: trajectories, N(D+1) runs "
                   "(default 16)")
    p.add_argument("--metric", action="extend", nargs="+", metavar="NAME",
                   help="the scenario's metrics to record and analyse (default: all)")
    p.add_argument("--resume", action="store_true",
                   help="keep the finished runs in --out and run only the missing ones "
                   "(refused if study.json shows other code or FMUs recorded them)")
    p.add_argument("--resume-any", action="store_true",
                   help="--resume, keeping rows recorded by other headneck code or FMUs")
    _engine_options(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("fit", help="calibrate parameters against a reference curve "
                       "(differential evolution on dask)")
    p.add_argument("scenario", help="scenario name or .toml file")
    p.add_argument("--param", action="append", required=True, metavar="C.P=LOW:HIGH[:log]",
                   help="a fitted parameter and its search range (repeatable)")
    p.add_argument("--target", required=True, metavar="FILE:TIME_COL:VALUE_COL",
                   help="reference curve: a CSV file ('#' comment lines allowed) and two columns")
    p.add_argument("--signal", required=True, metavar="C.V",
                   help="the model signal compared with the target, e.g. plant.phi")
    p.add_argument("--time-offset", type=float, default=0.0, metavar="T",
                   help="model time = data time + T [s] (default 0)")
    p.add_argument("--window", metavar="T0:T1",
                   help="compare over this model-time window [s] (default: the overlap)")
    p.add_argument("--objective", choices=("rms", "iso18571"), default="rms",
                   help="rms: RMS difference; iso18571: 1 - ISO/TS 18571 overall rating")
    p.add_argument("--popsize", type=positive_count, default=10,
                   help="population per parameter (scipy's popsize, default 10)")
    p.add_argument("--maxiter", type=positive_count, default=30, help="generations at most (default 30)")
    p.add_argument("--force", action="store_true",
                   help="fit into a folder that holds an earlier fit (its files are replaced)")
    _engine_options(p)
    p.set_defaults(func=cmd_fit)



# --- calibration: constrained, several scenarios, several seeds (orchestrator.studies.calibration)
def cmd_calibrate(args):
    from orchestrator.studies import calibration
    spec = calibration.load_spec(args.spec)        # a bad spec is refused before any cluster
    if args.resume and not args.cross_validate:
        raise ValueError("--resume: only with --cross-validate (it reuses finished fits)")
    if args.cross_validate:
        from orchestrator.studies import crossval
        crossval.folds(spec)                       # a spec of one data set: refused here
        return _cross_validate(args, spec, output_folder(args.out))
    out = output_folder(args.out)
    res = calibration.calibrate(spec, seeds=args.seeds, popsize=args.popsize, maxiter=args.maxiter,
                                tol=args.tol, workers=args.workers, scheduler=args.scheduler,
                                out=str(out), command=sys.argv, **_timeouts(args))
    t = res.table
    print(f"best rating {res.rating:.4f} ({calibration.describe_objective(spec.objective)}); {t.get('feasible', 0)} of "
          f"{t.get('evaluated', 0)} points feasible, {t['n']} within {calibration.NEAR_BEST} "
          "of the best")
    for s in res.seeds:
        print(f"  seed {s.seed}: rating {s.rating:.4f}, {s.generations} generations, "
              f"{'converged' if s.converged else 'NOT converged'}")
    for name, value in res.best.items():
        q = t["params"].get(name, {})
        print(f"  {name} = {value:.6g}   (near-best {q.get('min', float('nan')):.4g}.."
              f"{q.get('max', float('nan')):.4g}, {q.get('share_of_range', float('nan')):.0%} of its range)")
    for f in res.files:
        print(f"wrote {f}")


def _cross_validate(args, spec, out):
    from orchestrator.studies import crossval
    cv = crossval.cross_validate(spec, seeds=args.seeds, popsize=args.popsize,
                                 maxiter=args.maxiter, tol=args.tol, workers=args.workers,
                                 scheduler=args.scheduler, out=str(out), command=sys.argv,
                                 resume=args.resume, **_timeouts(args))
    text = (out / "crossval.md").read_text().split("\n")
    first = next(i for i, line in enumerate(text) if line.startswith("| fitted on"))
    end = next(i for i in range(first, len(text)) if not text[i].startswith("|"))
    print("\n".join(text[first:end]))
    print(f"cross-validation: {len(cv.fits)} fits, {cv.wall_s:.0f} s")
    for f in cv.files:
        print(f"wrote {f}")


def _seed_list(text):
    try:
        seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected integers separated by commas") from None
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: a seed is repeated")
    bad = [x for x in seeds if not 0 <= x <= MAX_SEED]
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: seed {bad[0]}: expected whole numbers "
                                         f"from 0 to {MAX_SEED}")
    return seeds


def add_calibrate_command(sub):
    p = sub.add_parser("calibrate", help="constrained calibration: maximise a volunteer rating "
                       "subject to the thesis' experiments, several seeds, identifiability table")
    p.add_argument("spec", help="calibration spec (TOML), e.g. orchestrator/calibrations/one_pivot.toml")
    p.add_argument("--seeds", metavar="S1,S2,...", type=_seed_list, default=[1, 2, 3, 4, 5],
                   help="one differential-evolution run per seed (default 1,2,3,4,5)")
    p.add_argument("--popsize", type=positive_count, default=8,
                   help="population per parameter (scipy's popsize, default 8)")
    p.add_argument("--maxiter", type=positive_count, default=40,
                   help="generations at most per seed (default 40)")
    p.add_argument("--tol", type=float, default=0.01,
                   help="convergence: std of the population's costs <= 0.002 + tol * |mean| "
                   "(default 0.01)")
    p.add_argument("--workers", type=positive_count, metavar="N",
                   help="worker processes of the local dask cluster (default: the cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", type=scheduler_address,
                   help="use an existing dask cluster, e.g. tcp://host:8786 (see README)")
    _timeout_options(p)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--cross-validate", action="store_true",
                   help="fit on each data set of the objective alone (e.g. 15 g, 12 g) and on "
                   "all, every seed, and rate each best point on every set: OUT/crossval.md "
                   "and .csv label each figure in-sample or out-of-sample "
                   "(orchestrator/studies/crossval.py)")
    p.add_argument("--resume", action="store_true",
                   help="with --cross-validate: reuse the fits OUT already holds when their "
                   "study.json shows the same fit, code and FMUs")
    p.set_defaults(func=cmd_calibrate)


def _subparser(formatter):
    """The subcommands' parser class, with ``formatter`` (argparse gives them the default)."""
    class Parser(argparse.ArgumentParser):
        def __init__(self, *a, **k):
            k.setdefault("formatter_class", formatter)
            super().__init__(*a, **k)
    return Parser


def main(argv=None):
    from orchestrator.cosim.output import headneck_version
    parser = argparse.ArgumentParser(
        prog="headneck", formatter_class=HelpFormatter, epilog=EPILOG,
        description="Neuromuscular head-neck model as FMI 2.0 co-simulation components.")
    parser.add_argument("--version", action="version", version=f"headneck {headneck_version()}")
    sub = parser.add_subparsers(dest="command", required=True,
                                parser_class=_subparser(HelpFormatter))

    p = sub.add_parser("build", help="build every FMU into fmus/ (FMI 2.0) and fmus/fmi3/ "
                       "(FMI 3.0); skips what is up to date")
    p.add_argument("--force", action="store_true", help="rebuild even if the sources did not change")
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("list", help="list the scenarios with a one-line description")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("run", help="run a scenario: writes results.csv, results.png, prints metrics")
    p.add_argument("scenario", help="scenario name (see `headneck list`), a .toml file or an "
                   "exported .ssp archive")
    p.add_argument("--stop", type=positive_time, help="stop time [s] (default: the scenario's)")
    p.add_argument("--step", type=positive_time, help="communication step [s] (default 5e-5)")
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"),
                   help="master algorithm (default: the system's, gauss-seidel)")
    p.add_argument("--set", action="append", metavar="C.P=V",
                   help="override a parameter, e.g. observer.K2=320 (repeatable)")
    p.add_argument("--swap", action="append", metavar="C=FMU",
                   help="replace component C by another FMU for this run: a path, or the "
                   "name of a built one, e.g. plant=HeadNeckPlant (repeatable)")
    p.add_argument("--mode", choices=("fmi", "inprocess"), default="fmi",
                   help="fmi: through the FMUs (default); inprocess: the slave classes directly")
    p.add_argument("--stimuli", choices=("master", "fmu"), default="master",
                   help="apply stimuli from the master (default) or through a Stimuli FMU")
    p.add_argument("--fmi", type=int, choices=(2, 3),
                   help="FMI version of the FMUs (fmi mode): 2 (default, fmus/) or 3 "
                        "(fmus/fmi3/, built by `headneck build` from the same slaves); an "
                        ".ssp archive: its FMUs' version")
    p.add_argument("--variant", help="run one variant of a scenario family (see its file)")
    p.add_argument("--record", action="append", metavar="C.V", help=RECORD_HELP)
    p.add_argument("--record-interval", type=positive_time, metavar="S",
                   help="record every S seconds (default: the scenario's, 1e-3; the step "
                   "5e-5 for CFC-filtered loads such as the nij_cfc metric)")
    p.add_argument("--param-file", metavar="FILE.ssv", help=PARAM_FILE_HELP)
    p.add_argument("--out", help="output folder (default out/SCENARIO)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("export", help="write a scenario as a self-contained SSP archive")
    p.add_argument("scenario", help="scenario name or path to a .toml file")
    p.add_argument("--out", required=True, help="archive to write, e.g. step.ssp; an existing "
                   "file is replaced (once the new archive is complete)")
    p.add_argument("--set", action="append", metavar="C.P=V", help="override a parameter")
    p.add_argument("--param-file", metavar="FILE.ssv", help=PARAM_FILE_HELP)
    p.add_argument("--variant", metavar="LABEL", help="export one variant of a scenario family "
                   "(default: its base run; `headneck list` shows the labels)")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version of the archive's FMUs: 2 (default) or 3 (SSP 1.0 with "
                        "FMI 3.0 components, docs/fmi3.md)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("report", help="run every thesis experiment and write report.md + PNGs")
    p.add_argument("--out", default="report", help="output folder (default report/)")
    p.add_argument("--processes", "--workers", type=positive_count, dest="processes",
                   metavar="N", help="worker processes of the local dask cluster "
                   "(default: the cores, at most 4)")
    p.add_argument("--scheduler", metavar="ADDRESS", type=scheduler_address,
                   help="run on an existing dask cluster, e.g. tcp://host:8786 (see README)")
    _timeout_options(p)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("bench", help="time the closed loop in fmi and in-process mode")
    p.add_argument("--repeats", type=positive_count, default=5,
                   help="runs per mode (median and spread; a figure whose spread exceeds "
                        "25 %% reads 'too noisy to measure')")
    p.add_argument("--stop", type=positive_time, default=1.0, help="simulated time per run [s]")
    p.add_argument("--against", metavar="REV", type=revision,
                   help="build git revision REV in a temporary worktree and time both side by side")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("params", help="every parameter of every FMU of a system: default, "
                       "unit, accepted range, description, physiological range and source")
    p.add_argument("component", nargs="?",
                   help="only this component (e.g. plant) or FMU (e.g. NeckPlant)")
    p.add_argument("--system", default="closed_loop",
                   help="system name in orchestrator/systems or an .ssd file")
    p.add_argument("--format", choices=("md", "csv"), default="md",
                   help="markdown table or CSV (CSV keeps the sources whole)")
    p.set_defaults(func=cmd_params)

    p = sub.add_parser("animate", help="stick figure of a recorded run (thorax, neck, head) "
                       "as a GIF or MP4")
    p.add_argument("run_dir", help="a run's output folder (with results.csv) or a results.csv")
    p.add_argument("--out", required=True, help="x.gif (pillow) or x.mp4 (needs ffmpeg)")
    p.add_argument("--fps", type=positive_count, default=25, help="frames per second")
    p.add_argument("--speed", type=positive_time, default=0.1,
                   help="playback speed: simulated seconds per second of video")
    p.add_argument("--start", type=float, help="first time drawn [s] (default: the run's start, "
                   "or 50 ms before data time 0 for a run driven by measured data)")
    p.add_argument("--stop", type=positive_time, help="last time drawn [s] (default: the run's end)")
    p.set_defaults(func=cmd_animate)

    p = sub.add_parser("opensim", help="a recorded run as an OpenSim model (.osim) and motion "
                       "(.mot) that plays in OpenSim's viewer")
    p.add_argument("run_dir", help="a run's output folder (with results.csv) or a results.csv")
    p.add_argument("--out", required=True, help="output folder: receives NAME.osim and NAME.mot")
    p.add_argument("--name", help="file and model name (default: the run folder's name)")
    p.set_defaults(func=cmd_opensim)

    add_study_commands(sub)
    add_calibrate_command(sub)

    for p in [parser, *sub.choices.values()]:      # before or after the command
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of an error")
    args = parser.parse_args(argv)
    args.func(args)


def _message(err):
    """(exit code, one-line message) of an exception that ended a command."""
    from orchestrator.cosim.components import ComponentError
    from orchestrator.cosim.master import SimulationError
    if isinstance(err, UsageError):
        return 2, f"error: {err}"
    if isinstance(err, (ValueError, ComponentError, SimulationError)):
        return 1, str(err)
    if isinstance(err, OSError):
        where = f"{err.filename}: " if err.filename else ""
        return 1, f"{where}{err.strerror or err}"
    return 3, (f"internal error: {type(err).__name__}: {err}\n"
               "  (a bug in headneck: rerun with --debug for the traceback and report it)")


def call(argv):
    """Run the command line ``argv`` (without the program name); returns the exit code.
    Errors become one line on stderr, with the traceback only under ``--debug``."""
    command = next((a for a in argv if not a.startswith("-")), "")
    prefix = f"headneck {command}".strip()
    from orchestrator.cosim import interrupts
    interrupts.install()        # SIGINT/SIGTERM: never raised inside an FMU's code
    _MADE.clear()               # this command's folders only
    try:
        return _call(argv, prefix)
    finally:
        _remove_empty_made()        # after a success every made folder holds its files


def _call(argv, prefix):
    from orchestrator.cosim import interrupts
    try:
        main(argv)
        _MADE.clear()
        return 0
    except SystemExit as err:            # argparse (code 0 or 2) and commands' own messages
        if isinstance(err.code, str):
            print(err.code, file=sys.stderr)
            return 1
        return err.code or 0
    except interrupts.Terminated:        # SIGTERM: every finally ran, temporary folders gone
        print(f"{prefix}: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted by the user", file=sys.stderr)
        return 130
    except BrokenPipeError:              # `headneck list | head`: the reader left, not an error
        sys.stdout = open(os.devnull, "w")
        return 0
    except Exception as err:             # noqa: BLE001 -- the one place errors become exit codes
        if "--debug" in argv:
            traceback.print_exc()
        code, message = _message(err)
        print(f"{prefix}: {message}", file=sys.stderr)
        return code


def entry():
    """The console script: :func:`call`, its return value the exit code."""
    sys.exit(call(sys.argv[1:]))


if __name__ == "__main__":
    entry()
