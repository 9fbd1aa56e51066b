"""Benchmark of the closed loop: µs per step in fmi and in-process mode.

Run with ``headneck bench`` (or ``python -m orchestrator.bench``).  Targets
on the 2-vCPU project machine: fmi mode <= 1.0 s per simulated second
(50 µs per 0.05 ms step); orchestration overhead (fmi - inprocess) <= 20 µs
per step.  Timings on a VM scatter by ±25 %: the best of several runs counts.
"""
import argparse

from . import runner


def best_run(mode, repeats, stop):
    best = None
    for _ in range(repeats):
        r = runner.run("step", stop=stop, mode=mode, record=["plant.phi"]).result
        best = r.wall_time if best is None else min(best, r.wall_time)
    return best, r.steps


def main(repeats=3, stop=1.0):
    results = {}
    for mode in ("fmi", "inprocess"):
        wall, steps = best_run(mode, repeats, stop)
        results[mode] = wall / steps * 1e6
        print(f"{mode:>10}: {wall / stop:6.3f} s per simulated second, "
              f"{results[mode]:6.1f} µs per step (best of {repeats}, {steps} steps)")
    over = results["fmi"] - results["inprocess"]
    print(f"{'overhead':>10}: {over:6.1f} µs per step (fmi - inprocess); "
          f"ratio fmi/inprocess = {results['fmi'] / results['inprocess']:.2f}")
    print(f"targets: fmi <= 50 µs/step [{'met' if results['fmi'] <= 50 else 'MISSED'}], "
          f"overhead <= 20 µs/step [{'met' if over <= 20 else 'MISSED'}]")
    return results


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stop", type=float, default=1.0)
    a = ap.parse_args()
    main(a.repeats, a.stop)
