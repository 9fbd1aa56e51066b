"""``headneck animate``: a stick figure of a recorded run (thorax, neck, head) over time.

Drawn in the T1 frame's origin, lab axes (x forward, z up, metres): the thorax
pitched by ``plant.theta_T1`` (upright when the run did not record it), the
neck from the lower pivot to the upper pivot, the head as a circle about its
CG with a line towards the face.  Positions come from
``plant_src.physics.head_kinematics`` (the plant's own equation) with the run's
plant parameters from ``results.json`` over the plant's defaults.

One-pivot plant: the neck and head turn together by ``plant.phi`` (relative
to T1).  A two-pivot plant publishes both joint angles; the first pair of
:data:`TWO_PIVOT` columns the run recorded is drawn as two links (lower joint:
neck relative to T1; upper joint: head relative to the neck).

GIF through matplotlib's PillowWriter (pillow is a matplotlib dependency),
MP4 through FFMpegWriter (needs ``ffmpeg`` on PATH).
"""
import csv
import json
import math
from pathlib import Path

import numpy as np

from orchestrator.errors import HeadneckError
from orchestrator.progress import Progress

# (lower joint, upper joint) column pairs a two-pivot plant may publish [rad, + flexion]
TWO_PIVOT = (("plant.q_lower", "plant.q_upper"), ("plant.q1", "plant.q2"), ("plant.phi_lower", "plant.phi_upper"),
             ("plant.phi1", "plant.phi2"))
# thorax outline in the thorax frame [m] (T1 at the origin; a sketch, not part of the model)
THORAX = ((-0.10, 0.0), (0.07, 0.0), (0.09, -0.25), (-0.12, -0.25))
HEAD_RADIUS = 0.085     # m, drawn only (a head of ~0.17 m sagittal depth)


def read_run(path):
    """(columns {name: array}, sidecar dict) of a run folder or its results.csv."""
    path = Path(path)
    csv_path = path / "results.csv" if path.is_dir() else path
    if not csv_path.exists():
        raise HeadneckError(f"{path}: no results.csv (expected a `headneck run --out` folder "
                            "or a results.csv)")
    with open(csv_path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise HeadneckError(f"{csv_path}: no recorded rows")
    header = rows[0]
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:] if len(r) == len(header)])
    except ValueError as err:
        raise HeadneckError(f"{csv_path}: {err}") from None
    cols = {name: data[:, i] for i, name in enumerate(header)}
    if "time" not in cols or not ("plant.phi" in cols or _two_pivot(cols)):
        raise HeadneckError(f"{csv_path}: needs columns time and plant.phi (or a two-pivot "
                            f"pair of {TWO_PIVOT}); has {header}")
    side = csv_path.with_suffix(".json")
    sidecar = json.loads(side.read_text()) if side.exists() else {}
    return cols, sidecar


def thorax_pitch(cols, pair=None):
    """θ_T1 [rad] per sample: recorded, or head pitch in the lab minus the joint angle(s)
    (``plant.head_pitch`` = φ + θ_T1), or 0 (the thesis' thorax does not pitch)."""
    if "plant.theta_T1" in cols:
        return cols["plant.theta_T1"]
    if "plant.head_pitch" in cols:
        joints = sum(cols[c] for c in pair) if pair else cols["plant.phi"]
        return cols["plant.head_pitch"] - joints
    return np.zeros_like(cols["time"])


def _two_pivot(cols):
    return next((pair for pair in TWO_PIVOT if all(c in cols for c in pair)), None)


def _geometry(sidecar):
    """(pivot (x, z), neck length, head CG (x, z) in the head frame) [m] of the run's plant."""
    from plant_src import physics
    p = physics.PlantParameters()
    values = sidecar.get("settings", {}).get("parameters", {}).get("plant", {})
    get = lambda name: float(values.get(name, getattr(p, name)))      # noqa: E731
    return p.pivot, get("neck_length"), (get("cg_head_x"), get("cg_head_z"))


def _position(angle, theta, base, offset):
    """Lab position [m] of ``offset`` (in a link turned by ``angle`` relative to the thorax)
    from ``base`` (thorax frame), thorax pitched by ``theta``: physics.head_kinematics."""
    from plant_src import physics
    _, x, z, *_ = physics.head_kinematics(angle, 0.0, 0.0, theta, 0.0, 0.0, 0.0, 0.0, 1.0,
                                          base[0], base[1], offset[0], offset[1])
    return x, z


def frames(cols, sidecar):
    """Per recorded sample: dict of the points to draw (lab axes, T1 origin) and angles."""
    (px, pz), L, (hx, hz) = _geometry(sidecar)
    pair = _two_pivot(cols)
    theta = thorax_pitch(cols, pair)
    pair = _two_pivot(cols)
    out = []
    for k in range(len(cols["time"])):
        th = float(theta[k])
        q1 = float(cols[pair[0]][k]) if pair else float(cols["plant.phi"][k])
        q2 = float(cols[pair[1]][k]) if pair else 0.0
        pivot = _position(0.0, th, (0.0, 0.0), (px, pz))
        top = _position(q1, th, (px, pz), (0.0, L))
        # the head turns by q1 + q2 about the upper pivot (q2 = 0 on the one-pivot plant)
        tx, tz = top
        cgx, cgz = _position(q1 + q2, th, (0.0, 0.0), (hx, hz))
        cg = (tx + cgx, tz + cgz)
        fx, fz = _position(q1 + q2, th, (0.0, 0.0), (HEAD_RADIUS, 0.0))
        thorax = [_position(0.0, th, (0.0, 0.0), c) for c in THORAX]
        out.append(dict(time=float(cols["time"][k]), theta=th, q1=q1, q2=q2, pivot=pivot,
                        top=top, cg=cg, face=(cg[0] + fx, cg[1] + fz), thorax=thorax,
                        head_pitch=th + q1 + q2))
    return out, pair


def _default_start(sidecar, t0):
    """50 ms before data time 0 for a run driven by measured data, else the run's start."""
    offset = _data_offset(sidecar)
    return max(t0, offset - 0.05) if offset > 0 else t0


def animate(run_dir, out, fps=25, speed=0.1, start=None, stop=None):
    """Write the animation of a recorded run to ``out`` (.gif or .mp4); returns its path.

    ``speed``: simulated seconds per second of video (0.1: ten times slower than real
    time); ``start``/``stop``: the time span drawn [s, model time]."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    out = Path(out)
    if out.suffix not in (".gif", ".mp4"):
        raise HeadneckError(f"--out {out}: expected a file name ending in .gif or .mp4")
    if out.suffix == ".mp4" and not animation.FFMpegWriter.isAvailable():
        # before any figure or animation exists (one deleted unsaved makes matplotlib warn)
        raise HeadneckError(f"--out {out}: MP4 needs ffmpeg on PATH (not found); "
                            "write a .gif instead")
    cols, sidecar = read_run(run_dir)
    t = cols["time"]
    start = _default_start(sidecar, float(t[0])) if start is None else start
    stop = float(t[-1]) if stop is None else stop
    if not start < stop or start > t[-1]:
        raise HeadneckError(f"--start {start:g} / --stop {stop:g} s: expected start < stop "
                            f"within the run's {t[0]:g}-{t[-1]:g} s")
    n = max(2, int(round((stop - start) / speed * fps)) + 1)
    times = np.linspace(start, stop, n)
    idx = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    sub = {name: col[idx] for name, col in cols.items()}
    shots, pair = frames(sub, sidecar)
    offset = _data_offset(sidecar)

    fig, ax = plt.subplots(figsize=(5.0, 5.0), layout="constrained")
    pts = np.array([p for s in shots for p in (s["pivot"], s["top"], s["cg"], *s["thorax"])])
    pad = HEAD_RADIUS + 0.02
    ax.set_xlim(pts[:, 0].min() - pad, pts[:, 0].max() + pad)
    ax.set_ylim(pts[:, 1].min() - 0.02, pts[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m] (lab axes, + forward), from T1")
    ax.set_ylabel("z [m] (+ up)")
    thorax = plt.Polygon(shots[0]["thorax"], closed=True, fc="0.85", ec="0.4")
    ax.add_patch(thorax)
    neck, = ax.plot([], [], "-", color="tab:red", lw=4, solid_capstyle="round")
    head = plt.Circle(shots[0]["cg"], HEAD_RADIUS, fc="wheat", ec="0.3", lw=1.2)
    ax.add_patch(head)
    face, = ax.plot([], [], "-", color="0.2", lw=1.5)
    joints, = ax.plot([], [], "o", color="k", ms=4)
    label = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8,
                    family="monospace")
    ax.set_title(f"{sidecar.get('scenario', Path(run_dir).name)}"
                 + (" (two-pivot)" if pair else ""), fontsize=9)

    def draw(k):
        s = shots[k]
        thorax.set_xy(s["thorax"])
        neck.set_data([s["pivot"][0], s["top"][0]], [s["pivot"][1], s["top"][1]])
        head.center = s["cg"]
        face.set_data([s["cg"][0], s["face"][0]], [s["cg"][1], s["face"][1]])
        joints.set_data([s["pivot"][0], s["top"][0]], [s["pivot"][1], s["top"][1]])
        when = f"t = {s['time']:.3f} s"
        if offset:
            when += f"  (data {1e3 * (s['time'] - offset):+.0f} ms)"
        angles = (f"head rel. T1 {math.degrees(s['q1'] + s['q2']):6.1f} deg\n"
                  f"head in lab  {math.degrees(s['head_pitch']):6.1f} deg")
        if pair:
            angles += (f"\nlower joint  {math.degrees(s['q1']):6.1f} deg"
                       f"\nupper joint  {math.degrees(s['q2']):6.1f} deg")
        label.set_text(f"{when}\n{angles}")
        return thorax, neck, head, face, joints, label

    anim = animation.FuncAnimation(fig, draw, frames=len(shots), blit=False)
    if out.suffix == ".gif":
        writer = animation.PillowWriter(fps=fps)
    else:
        writer = animation.FFMpegWriter(fps=fps)
    out.parent.mkdir(parents=True, exist_ok=True)
    # drawing a frame takes 0.1-0.5 s (a 100-frame GIF: up to a minute): count, rate, ETA
    progress = Progress(len(shots), f"animate {out.name}", unit="frame", delay=2.0)
    try:
        anim.save(str(out), writer=writer, progress_callback=lambda i, n: progress(i + 1, n))
    finally:
        progress.close()
        plt.close(fig)
    return out


def _data_offset(sidecar):
    """The time_offset [s] of the run's scenario (0 if it has none or is not a shipped one)."""
    name = str(sidecar.get("scenario", "")).split("[")[0]
    if not name:
        return 0.0
    try:
        from orchestrator.experiments.scenario import load
        return load(name, stimuli=False).time_offset
    except Exception:           # noqa: BLE001 -- not a shipped scenario
        return 0.0
