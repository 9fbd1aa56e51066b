"""What `headneck run` and `headneck animate` tell a person (issue #28, "a newcomer's first
hour"): which run of a family runs, a mistyped scenario name, an FMU named by its built
name, progress and the one-off kernel compilation.  Each test runs the command line in a
subprocess, as a user would."""
import os
from pathlib import Path
import subprocess
import sys

from PIL import Image

ROOT = Path(__file__).resolve().parents[1]


def headneck(*args, cwd, env=None, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def png_title(path):
    return Image.open(path).text.get("Title", "")


def test_a_family_run_without_variant_says_it_runs_the_base_and_titles_one_run(fmus, tmp_path):
    """Like `export`, `run` of a family without --variant says on stderr that it runs the
    base run and names the labels; the figure's title names the run it shows, not the
    family's "active vs passive"."""
    out = headneck("run", "impact_jari4", "--stop", "0.02", "--out", str(tmp_path / "base"),
                   cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "impact_jari4 is a family; running its base run" in out.stderr, out.stderr
    assert '"active", "passive"' in out.stderr and "--variant LABEL" in out.stderr, out.stderr
    title = png_title(tmp_path / "base" / "results.png")
    assert "base run" in title and "impact_jari4" in title, title
    assert " vs " not in title, title

    one = headneck("run", "impact_jari4", "--variant", "Passive", "--stop", "0.02", "--out",
                   str(tmp_path / "passive"), cwd=tmp_path)
    assert one.returncode == 0, one.stderr
    assert "base run" not in one.stderr, one.stderr
    title = png_title(tmp_path / "passive" / "results.png")
    assert "variant 'passive'" in title and " vs " not in title, title

    single = headneck("run", "step", "--stop", "0.02", "--out", str(tmp_path / "step"),
                      cwd=tmp_path)
    assert single.returncode == 0 and "family" not in single.stderr, single.stderr
    assert png_title(tmp_path / "step" / "results.png").startswith("step: ")   # its description


def test_a_mistyped_scenario_name_is_refused_with_the_closest_names(tmp_path):
    """`run stpe`: exit 1 (a bad name, as every unknown name the CLI refuses), the closest
    shipped names (difflib), the known ones, no traceback; the same from `export`."""
    for argv in (("run", "stpe"), ("export", "stpe", "--out", str(tmp_path / "x.ssp"))):
        out = headneck(*argv, cwd=tmp_path, timeout=60)
        assert out.returncode == 1, out.stderr
        assert "Traceback" not in out.stderr, out.stderr
        assert "no scenario 'stpe'; did you mean step?" in out.stderr, out.stderr
        assert "known scenarios: " in out.stderr
    several = headneck("run", "impact_nbdl51", cwd=tmp_path, timeout=60).stderr
    assert "did you mean impact_nbdl15 or " in several, several
    far = headneck("run", "xyzzy", cwd=tmp_path, timeout=60)
    assert far.returncode == 1 and "did you mean" not in far.stderr, far.stderr


def test_swap_takes_a_built_fmus_name_as_well_as_a_path(fmus, tmp_path):
    """`--swap plant=HeadNeckPlant` runs the FMU built as fmus/HeadNeckPlant.fmu (the run's
    results.json names the file it ran), like its path does; an unknown name is refused
    with the built FMUs listed."""
    import json
    for i, fmu in enumerate(("HeadNeckPlant", "HeadNeckPlant.fmu", str(fmus["HeadNeckPlant"]))):
        out = headneck("run", "step", "--stop", "0.01", "--swap", f"plant={fmu}",
                       "--out", str(tmp_path / f"o{i}"), cwd=tmp_path)
        assert out.returncode == 0, out.stderr
        ran = json.loads((tmp_path / f"o{i}" / "results.json").read_text())["fmus"]["plant"]
        assert Path(ran["path"]) == fmus["HeadNeckPlant"], (fmu, ran)
    bad = headneck("run", "step", "--stop", "0.01", "--swap", "plant=HeadNekPlant",
                   cwd=tmp_path, timeout=60)
    assert bad.returncode == 1 and "Traceback" not in bad.stderr, bad.stderr
    assert "--swap plant=HeadNekPlant" in bad.stderr and "did you mean HeadNeckPlant" in bad.stderr
    for name in ("DelayLine", "HeadNeckPlant", "NeckObserver", "NeckPlant", "SMCController"):
        assert name in bad.stderr.split("built FMUs in ")[1], bad.stderr


def test_animate_shows_its_progress_with_an_eta(fmus, tmp_path):
    """`animate` drew for half a minute without a word: now frames done, rate and time
    left on stderr (orchestrator.progress: log lines when not on a terminal)."""
    run = headneck("run", "step", "--stop", "0.1", "--out", str(tmp_path / "r"), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    out = headneck("animate", str(tmp_path / "r"), "--out", str(tmp_path / "a.gif"),
                   "--stop", "0.06", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    frames = round(0.06 / 0.1 * 25) + 1            # speed 0.1, 25 frames per second
    last = [line for line in out.stderr.splitlines() if line.startswith("animate a.gif: ")][-1]
    assert last.startswith(f"animate a.gif: {frames}/{frames} frames (100 %)"), out.stderr
    assert "s elapsed" in last and "s left" in last, last
    assert (tmp_path / "a.gif").stat().st_size > 0


def test_animate_refuses_mp4_without_ffmpeg_in_one_line(fmus, tmp_path):
    """No ffmpeg on PATH: one line naming the option and the way out, exit 1, no file and no
    matplotlib warning after it (the refusal came after the animation was made, and
    matplotlib warned that it was deleted unsaved)."""
    run = headneck("run", "step", "--stop", "0.05", "--out", str(tmp_path / "r"), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    empty = tmp_path / "no-ffmpeg"
    empty.mkdir()
    out = headneck("animate", str(tmp_path / "r"), "--out", str(tmp_path / "a.mp4"),
                   cwd=tmp_path, env={"PATH": str(empty)})
    assert out.returncode == 1, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"headneck animate: --out {tmp_path / 'a.mp4'}: MP4 needs ffmpeg on PATH (not found); "
        "write a .gif instead"], out.stderr
    assert not (tmp_path / "a.mp4").exists()


def _warm_kernels_without_loops(tmp_path):
    """A kernel cache folder holding what `headneck build` compiled (the slaves' kernels)
    but no compiled loop: an in-process run's first step compiles its loop."""
    import shutil
    from plant_src.fmi_interface import kernel_cache_dir
    cache = tmp_path / "cache"
    if Path(kernel_cache_dir()).is_dir():
        shutil.copytree(kernel_cache_dir(), cache, ignore=lambda d, names: [
            n for n in names if n.startswith("_hn_loop_") or n.startswith("compile_seconds")])
    return cache


def test_a_cold_inprocess_run_says_once_that_it_compiles_and_a_warm_one_does_not(fmus, tmp_path):
    """A first in-process run of a system compiles its loop (and, with an empty cache,
    the kernels) for 10-30 s: it says so once, beforehand, on stderr; the next run, which
    loads them from the cache, says nothing."""
    env = {"HEADNECK_CACHE_DIR": str(_warm_kernels_without_loops(tmp_path))}
    argv = ("run", "step", "--stop", "0.01", "--mode", "inprocess")
    cold = headneck(*argv, "--out", str(tmp_path / "cold"), cwd=tmp_path, env=env)
    assert cold.returncode == 0, cold.stderr
    said = [line for line in cold.stderr.splitlines() if "compiling kernels" in line]
    assert len(said) == 1, cold.stderr
    assert said[0].startswith("headneck: compiling kernels (first run, ~"), said
    warm = headneck(*argv, "--out", str(tmp_path / "warm"), cwd=tmp_path, env=env)
    assert warm.returncode == 0 and "compiling" not in warm.stderr, warm.stderr
    # the same trajectory either way
    assert ((tmp_path / "cold" / "results.csv").read_text()
            == (tmp_path / "warm" / "results.csv").read_text())
