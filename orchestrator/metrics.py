"""Response metrics of recorded signals (the one place they are defined).

All take a time vector ``t`` [s] and a signal ``y`` and an optional window
``after``/``before`` [s].  Angles in rad, times in s.
"""
import numpy as np


def _window(t, y, after=None, before=None):
    t, y = np.asarray(t), np.asarray(y)
    m = np.ones(len(t), bool)
    if after is not None:
        m &= t >= after
    if before is not None:
        m &= t <= before
    if not m.any():
        raise ValueError(f"metric window [{after}, {before}] s holds no samples")
    return t[m], y[m]


def rise_time(t, y, target, initial=0.0, lo=0.1, hi=0.9, **w):
    """Time [s] from crossing lo to crossing hi of the way from ``initial`` to ``target``."""
    t, y = _window(t, y, **w)
    frac = (y - initial) / (target - initial)
    i_lo = np.argmax(frac >= lo) if (frac >= lo).any() else None
    i_hi = np.argmax(frac >= hi) if (frac >= hi).any() else None
    if i_lo is None or i_hi is None:
        return float("nan")
    return float(t[i_hi] - t[i_lo])


def overshoot(t, y, target, initial=0.0, **w):
    """Largest excursion beyond ``target`` in % of the step (0 if none)."""
    t, y = _window(t, y, **w)
    step = target - initial
    return float(max(0.0, np.max((y - target) / step)) * 100.0)


def final_value(t, y, window=0.1, **w):
    """Mean over the last ``window`` seconds."""
    t, y = _window(t, y, **w)
    return float(np.mean(y[t >= t[-1] - window]))


def peak(t, y, **w):
    """Signed value of largest magnitude."""
    t, y = _window(t, y, **w)
    return float(y[np.argmax(np.abs(y))])


def peak_time(t, y, **w):
    """Time [s] of the value of largest magnitude."""
    t, y = _window(t, y, **w)
    return float(t[np.argmax(np.abs(y))])


def maximum(t, y, **w):
    return float(np.max(_window(t, y, **w)[1]))


def minimum(t, y, **w):
    return float(np.min(_window(t, y, **w)[1]))


def peak_to_peak(t, y, window=0.2, **w):
    """Peak-to-peak over the last ``window`` seconds (residual oscillation)."""
    t, y = _window(t, y, **w)
    y = y[t >= t[-1] - window]
    return float(np.max(y) - np.min(y))


def settling_time(t, y, target, band=0.05, initial=0.0, **w):
    """Last time [s] the signal is outside target ± band·|step| (nan if it never settles)."""
    t, y = _window(t, y, **w)
    out = np.abs(y - target) > band * abs(target - initial)
    if out[-1]:
        return float("nan")
    if not out.any():
        return float(t[0])
    return float(t[np.nonzero(out)[0][-1] + 1])


KINDS = {
    "rise": rise_time, "overshoot": overshoot, "final": final_value, "peak": peak,
    "peak_time": peak_time, "max": maximum, "min": minimum, "p2p": peak_to_peak,
    "settling": settling_time,
}
UNITS = {"rise": "s", "overshoot": "%", "peak_time": "s", "settling": "s"}


def evaluate(kind, t, y, **options):
    """Evaluate the metric ``kind`` (a key of KINDS) with its options."""
    if kind not in KINDS:
        raise ValueError(f"metric kind {kind!r}: expected one of {sorted(KINDS)}")
    return KINDS[kind](t, y, **options)
