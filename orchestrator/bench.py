"""Benchmark of the closed loop: µs per step in fmi and in-process mode.

Run with ``headneck bench`` (or ``python -m orchestrator.bench``).  Targets
on the 2-vCPU project machine: fmi mode <= 1.0 s per simulated second
(50 µs per 0.05 ms step); orchestration overhead (fmi - inprocess) <= 20 µs
per step.  Timings on a VM scatter by ±25 %: the best of several runs counts.
"""
import argparse
import ctypes
import time

from . import runner
from .components import FmiComponent
from .scenario import SYSTEM_DIR
from .ssp import read_ssd


def best_run(mode, repeats, stop):
    best = None
    for _ in range(repeats):
        r = runner.run("step", stop=stop, mode=mode, record=["plant.phi"]).result
        best = r.wall_time if best is None else min(best, r.wall_time)
    return best, r.steps


def component_costs(steps=10000, h=5e-5):
    """µs per fmi2DoStep and per set+doStep+get of each FMU alone, wired as in the closed loop."""
    system = read_ssd(SYSTEM_DIR / "closed_loop.ssd")
    out = {}
    for name, comp in system.components.items():
        c = FmiComponent(name, comp.source)
        ins = [con.end_connector for con in system.connections if con.end == name]
        outs = sorted({con.start_connector for con in system.connections if con.start == name})
        vin = (ctypes.c_uint * len(ins))(*[c.variables[v][0] for v in ins])
        vout = (ctypes.c_uint * len(outs))(*[c.variables[v][0] for v in outs])
        xin, xout = (ctypes.c_double * len(ins))(), (ctypes.c_double * len(outs))()
        set_inputs, do_step, get_outputs = c.bind(vin, xin, vout, xout)
        c.setup(0.0, None)
        c.enter_init()
        c.set_values(comp.parameters)
        c.exit_init()
        best_step = best_full = float("inf")
        k0 = 0
        for _ in range(3):                    # best of 3: this VM's timings scatter
            t0 = time.perf_counter()
            for k in range(k0, k0 + steps):
                do_step(k * h, h)
            t1 = time.perf_counter()
            for k in range(k0 + steps, k0 + 2 * steps):
                set_inputs()
                do_step(k * h, h)
                get_outputs()
            t2 = time.perf_counter()
            k0 += 2 * steps
            best_step, best_full = min(best_step, t1 - t0), min(best_full, t2 - t1)
        out[c.model_name] = (best_step / steps * 1e6, best_full / steps * 1e6)
        c.close()
    return out


def main(repeats=3, stop=1.0):
    print("per FMU, alone (fmi2DoStep only / set + doStep + get), µs:")
    for model, (step_only, full) in component_costs().items():
        print(f"{model:>14}: {step_only:6.1f} / {full:6.1f}")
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
