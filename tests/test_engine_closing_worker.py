"""A worker that a signal reached hands its unfinished runs back, and they run elsewhere
(issue #28's note: a closing worker's refused runs came back as failed runs).

A signal to a worker removes its FMU folders and makes it refuse new ones
(``engine._remove_fmus_on_signals``, ``interrupts.remove_fmu_folders``): a run under way or
still to come there fails with "this process is closing", which says nothing about the run.
``engine.run_batch`` hands such runs back (:class:`engine.HandedBack`), the client runs them
again, preferably on another worker, and a nanny's worker that got SIGINT alone ends itself
after ``CLOSING_GRACE_S`` so that its nanny starts a fresh one.  Real LocalCluster, real
worker processes, real fmi-mode runs; no mocks.  Planted: ``run_batch`` without its two
``interrupts.closing`` checks (the refused runs come back as failed rows), and the handler
without ``_end_unless_closed`` (the cluster stays one worker short, refusing).
"""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_run_batch_hands_back_what_ran_while_the_process_closed(tmp_path):
    """In a fresh process (the removal takes every temporary folder of its process): the run
    during which the process begins closing, and those after it, are handed back; the one
    before keeps its result."""
    code = textwrap.dedent("""
        from orchestrator.cosim import interrupts
        from orchestrator.studies import engine
        def fn(i):
            if i == 1:
                interrupts.remove_fmu_folders()     # what the worker's signal handler does
            return 10 * i
        out = engine.run_batch(fn, [(i, i) for i in range(4)])
        print([(i, type(v).__name__ if isinstance(v, engine.HandedBack) else v)
               for i, v, _ in out])
    """)
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == ("[(0, 0), (1, 'HandedBack'), (2, 'HandedBack'), "
                                   "(3, 'HandedBack')]"), proc.stdout


def _run(i):
    """A real fmi-mode run whose stimuli come from a Stimuli FMU built and extracted for the
    run (a new FMU folder every run: refused on a closing worker); status, message and the
    worker's pid."""
    from orchestrator.experiments import runner
    try:
        runner.run("step", mode="fmi", stop=0.25, stimuli_via="fmu")
    except Exception as err:            # noqa: BLE001 -- the test reports it
        return "failed", f"{type(err).__name__}: {err}", os.getpid()
    return "ok", "", os.getpid()


def test_runs_of_a_worker_that_got_sigint_run_again_elsewhere(fmus):
    import cloudpickle
    from orchestrator.studies import engine as engine_mod
    from orchestrator.studies.engine import Engine
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # workers need not import tests
    n = 24
    got = {}
    with Engine(workers=2) as eng:
        pids = eng.client.run(os.getpid)                 # {address: pid}
        victim = sorted(pids.values())[0]
        for i, value in eng.as_completed(_run, list(range(n)), batch=2):
            got[i] = value
            if len(got) == 2:                            # both workers busy: SIGINT to one
                os.kill(victim, signal.SIGINT)
        handed_back = eng.stats["handed_back"]
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:               # its nanny replaced it
            now = eng.client.run(os.getpid)
            if len(now) == 2 and victim not in now.values():
                break
            time.sleep(0.5)
    assert sorted(got) == list(range(n))
    bad = {i: v for i, v in got.items() if not isinstance(v, tuple) or v[0] != "ok"}
    assert not bad, f"runs not ok after SIGINT to worker {victim}: {bad}"
    assert handed_back >= 1, "the SIGINT reached no run: the test proved nothing"
    assert len(now) == 2 and victim not in now.values(), \
        f"the worker that got SIGINT was not replaced ({engine_mod.CLOSING_GRACE_S} s): {now}"
