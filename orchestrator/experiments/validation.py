"""Validation against volunteer data: ISO/TS 18571 ratings, grades, peaks, corridor plots.

Time bases: a model run is in *model time* t_m; the volunteer tables are in
*data time* t_d (their record start, ``time_s``).  A scenario's csv stimuli
carry one ``time_offset`` T (``orchestrator/experiments/scenario.py``): t_m = t_d + T, so
the model's settling phase (the active neck finds its equilibrium) sits in
t_m < T.  Every function here takes T and works in data time.

ISO/TS 18571 (2014) rates a comparison curve against a reference curve in
[0, 1]: corridor (weight 0.4), phase (0.2), magnitude (0.2) and slope (0.2),
on both curves sampled at 10 kHz over the same interval.  The ratings come
from :mod:`orchestrator.experiments.iso18571` (numpy; tested to 1e-9 against
the package ``objective-rating-metrics``, whose numba DTW compiled for 6-12 s
in every new process).  Windows: head rotation relative to T1 over 0-300 ms of the
data; head x/z displacement relative to T1 over 0-200 ms only, because the
volunteer displacements are double integrals of accelerations that drift
after ~200 ms (``orchestrator/data/README.md``).

Signs: angles in rad, + = flexion; displacements in m, x forward, z up, lab
axes, head relative to T1 (as the data).
"""
from dataclasses import dataclass
import hashlib
import os
from pathlib import Path

import numpy as np

from orchestrator.experiments.iso18571 import WEIGHTS, ratings      # noqa: F401 -- WEIGHTS: API

RATE = 10_000.0                        # Hz, ISO/TS 18571 sampling rate
PARTS = ("overall",) + tuple(WEIGHTS)
GRADES = ((0.94, "excellent"), (0.80, "good"), (0.58, "fair"))      # else "poor"
ROTATION_WINDOW = (0.0, 0.300)          # s, data time
DISPLACEMENT_WINDOW = (0.0, 0.200)      # s, data time (displacements drift later)
DATA_DIR = Path(__file__).resolve().parents[1] / "data"
HEAD_RESPONSE = DATA_DIR / "head_response.csv"
CALIBRATION_DIR = Path(__file__).resolve().parents[1] / "calibrations"
# The shipped parameter files by the prefix of the variants that use them, each with the
# calibration spec it was fitted with: the spec's objective and constraints name the volunteer
# sets the file has seen (in-sample), so a new file and its spec move together.
SHIPPED_FILES = {"calibrated": ("calibrated.ssv", "one_pivot_joint.toml"),
                 "two-pivot": ("calibrated_two_pivot.ssv", "two_pivot_joint.toml")}


def fitted_on(variant):
    """The volunteer families (scenario names, ``validate_*``) whose data the shipped parameter
    file of ``variant`` was fitted to: those its calibration spec's objective or constraints
    run (SHIPPED_FILES); empty for a variant without a shipped file (e.g. ``thesis-active``)."""
    from orchestrator.tomlreader import tomllib
    spec = next((s for prefix, (_, s) in SHIPPED_FILES.items() if variant.startswith(prefix)), None)
    if spec is None:
        return frozenset()
    with open(CALIBRATION_DIR / spec, "rb") as f:
        d = tomllib.load(f)
    objective = d.get("objective", {})
    runs = objective.get("terms", [objective]) + d.get("constraints", [])
    return frozenset(r["scenario"] for r in runs if r.get("scenario", "").startswith("validate_"))


def grade(rating):
    """ISO/TS 18571 grade of a rating: excellent >= 0.94, good >= 0.80, fair >= 0.58, else poor
    ("n/a" for a missing rating)."""
    if rating is None or not np.isfinite(rating):
        return "n/a"
    for lo, name in GRADES:
        if rating >= lo:
            return name
    return "poor"


class NotCovered(ValueError):
    """A curve does not cover the rating window (e.g. a run stopped early)."""


def resample(t, y, window, rate=RATE):
    """(time, values) of y(t) linearly interpolated on a uniform ``rate`` grid over ``window``
    (both ends included).  Raises NotCovered when t does not cover the window."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    t0, t1 = window
    if len(t) < 2 or t[0] > t0 + 1e-9 or t[-1] < t1 - 1e-9:
        span = f"{t[0]:.4g}-{t[-1]:.4g} s" if len(t) else "no samples"
        raise NotCovered(f"curve covers {span}, the rating window is {t0:.4g}-{t1:.4g} s")
    n = int(round((t1 - t0) * rate)) + 1
    grid = t0 + np.arange(n) / rate
    return grid, np.interp(grid, t, y)


_CACHE = {}


_RESAMPLED = {}      # (id(t_ref), id(y_ref), window) -> (t_ref, y_ref, grid, values)


def _resampled_reference(t_ref, y_ref, window):
    """``resample(t_ref, y_ref, window)``, cached for the read-only arrays of a cached
    Reference (the same arrays for every run; the entry holds them, so their ids stay
    theirs); other arrays are resampled each time."""
    if isinstance(t_ref, np.ndarray) and isinstance(y_ref, np.ndarray) and not (
            t_ref.flags.writeable or y_ref.flags.writeable):
        key = (id(t_ref), id(y_ref), tuple(window))
        got = _RESAMPLED.get(key)
        if got is None or got[0] is not t_ref or got[1] is not y_ref:
            if len(_RESAMPLED) > 256:
                _RESAMPLED.clear()
            got = (t_ref, y_ref) + resample(t_ref, y_ref, window)
            _RESAMPLED[key] = got
        return got[2], got[3]
    return resample(t_ref, y_ref, window)


def rating(t_ref, y_ref, t_cmp, y_cmp, window):
    """ISO/TS 18571 ratings {overall, corridor, phase, magnitude, slope} of the comparison
    curve (t_cmp, y_cmp) against the reference (t_ref, y_ref) over ``window`` [s], both in the
    same time base and resampled to 10 kHz.  Overall = 0.4 corridor + 0.2 (phase + magnitude
    + slope)."""
    tr, yr = _resampled_reference(t_ref, y_ref, window)
    _, yc = resample(t_cmp, y_cmp, window)
    key = hashlib.sha1(np.concatenate([tr, yr, yc]).tobytes()).hexdigest()
    if key not in _CACHE:
        parts = ratings(yr, yc)
        if len(_CACHE) > 256:          # a sweep worker rates many runs: keep memory bounded
            _CACHE.clear()
        _CACHE[key] = parts
    return dict(_CACHE[key])


@dataclass(frozen=True)
class Reference:
    """One volunteer channel: data time [s], mean and SD (and min/max if in the table)."""
    time: np.ndarray
    mean: np.ndarray
    sd: np.ndarray
    name: str


_TABLES = {}         # (absolute path, size, mtime_ns) -> structured array (read-only)
_REFERENCES = {}     # (table key, quantity, unit, time) -> Reference


def _file_key(path):
    """(absolute path, size, mtime_ns) of a file: a cached table is read again once the
    file changes."""
    try:
        st = os.stat(path)
    except OSError as err:
        raise ValueError(f"table {Path(path)}: {err.strerror}") from None
    return (os.path.abspath(path), st.st_size, st.st_mtime_ns)


def read_table(path):
    """A csv table with ``#`` comment lines before its header as a numpy structured array.

    Read once per process and file (cached by path, size and modification time: every
    metric of every run of a study reads the same volunteer table); the array is
    read-only."""
    key = _file_key(path)
    got = _TABLES.get(key)
    if got is None:
        try:
            text = Path(path).read_text()
        except OSError as err:
            raise ValueError(f"table {Path(path)}: {err.strerror}") from None
        lines = [r for r in text.splitlines() if r.strip() and not r.startswith("#")]
        got = np.genfromtxt(lines, delimiter=",", names=True)
        got.flags.writeable = False
        if len(_TABLES) > 64:          # bounded: a long-lived process may read many tables
            _TABLES.clear()
        _TABLES[key] = got
    return got


def read_reference(path=HEAD_RESPONSE, quantity="head_pitch_rel_t1", unit="rad", time="time_s"):
    """The ``<quantity>_mean_<unit>`` and ``_sd_`` columns of a volunteer table (two ``#`` lines,
    a header, rows; ``orchestrator/data/README.md``).  Cached as :func:`read_table`: the
    same Reference object while the file is unchanged."""
    path = Path(path)
    d = read_table(path)
    key = (_file_key(path), quantity, unit, time)
    got = _REFERENCES.get(key)
    if got is not None:
        return got
    cols = {c: f"{quantity}_{c}_{unit}" for c in ("mean", "sd")}
    missing = [c for c in [time, *cols.values()] if c not in (d.dtype.names or ())]
    if missing:
        raise ValueError(f"reference table {path}: no column(s) {missing}; columns: "
                         f"{list(d.dtype.names or ())}")
    got = Reference(d[time], d[cols["mean"]], d[cols["sd"]], quantity)
    if len(_REFERENCES) > 256:
        _REFERENCES.clear()
    _REFERENCES[key] = got
    return got


def to_data_time(t_model, time_offset):
    """Data time [s] of model times: t_d = t_m - time_offset."""
    return np.asarray(t_model, float) - float(time_offset)


def relative_to_start(t_data, y, t_start=0.0):
    """y minus its value at data time ``t_start`` (displacements are changes from the start)."""
    return np.asarray(y, float) - float(np.interp(t_start, t_data, y))


def rate_against(t_model, y_model, reference, time_offset, window, relative=False):
    """ISO ratings of a model signal (model time) against a Reference's mean (data time).
    ``relative``: rate the change of the model signal since data time ``window[0]``."""
    td = to_data_time(t_model, time_offset)
    y = relative_to_start(td, y_model, window[0]) if relative else np.asarray(y_model, float)
    return rating(reference.time, reference.mean, td, y, window)


def peak(t_model, y_model, time_offset, window=ROTATION_WINDOW):
    """(value, data time [s]) of the largest |y| within ``window`` of data time."""
    td = to_data_time(t_model, time_offset)
    m = (td >= window[0] - 1e-9) & (td <= window[1] + 1e-9)
    if not m.any():
        return float("nan"), float("nan")
    i = int(np.argmax(np.abs(np.asarray(y_model)[m])))
    return float(np.asarray(y_model)[m][i]), float(td[m][i])


def plot_sensitivity(sensitivity_csv, path, metrics=("peak_rotation", "iso_rotation"),
                     titles=None):
    """Morris mu* (with its 95 % confidence interval) per parameter, one panel per metric, from
    a ``headneck sweep --method morris`` ``sensitivity.csv``; parameters sorted by the first
    metric's mu*.  Writes ``path`` (PNG) and returns it."""
    import csv
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    with open(sensitivity_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    by = {m: {r["parameter"]: (float(r["mu_star"]), float(r["mu_star_conf"]), float(r["mu"]))
              for r in rows if r["metric"] == m} for m in metrics}
    order = sorted(by[metrics[0]], key=lambda p: by[metrics[0]][p][0])
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 0.32 * len(order) + 1.4),
                             sharey=True, squeeze=False)
    for ax, m in zip(axes[0], metrics):
        vals = [by[m][p] for p in order]
        ax.barh(range(len(order)), [v[0] for v in vals], xerr=[v[1] for v in vals],
                color=["tab:blue" if v[2] >= 0 else "tab:orange" for v in vals], capsize=2)
        ax.set_title((titles or {}).get(m, m), fontsize=9)
        ax.set_xlabel("Morris μ* (blue: μ > 0, orange: μ < 0)", fontsize=8)
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks(range(len(order)))
    axes[0][0].set_yticklabels(order, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
