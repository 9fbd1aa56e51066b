"""A worker that a signal reached hands its unfinished runs back, and they run elsewhere
(issue #28's note: a closing worker's refused runs came back as failed runs).

A signal to a worker removes its FMU folders and makes it refuse new ones
(``engine._remove_fmus_on_signals``, ``interrupts.remove_fmu_folders``): a run under way or
still to come there fails with "this process is closing", which says nothing about the run.
``engine.run_batch`` hands such runs back (:class:`engine.HandedBack`), the worker retires
from the cluster (no new task there), the client runs them again elsewhere, and a
nanny's worker that got SIGINT alone ends itself after ``CLOSING_GRACE_S`` so that its nanny
starts a fresh one.  Real LocalCluster, real
worker processes, real fmi-mode runs; no mocks.  Planted: without ``_retire`` the closing
worker keeps taking the runs it hands back and each is refused four times (EngineError, 2 of
2); without ``_retire`` and the self-end, the same; without run_batch's two
``interrupts.closing`` checks the first test fails, and the cluster test passes (the
retirement alone moved every run in 3 of 3): the checks are the net for a worker that closes
without retiring (dask's own graceful close).
"""
import os
import signal
import subprocess
import sys
import textwrap
import time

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
    got, yielded = {}, []
    with Engine(workers=2) as eng:
        pids = eng.client.run(os.getpid)                 # {address: pid}
        victim = sorted(pids.values())[0]
        for i, value in eng.as_completed(_run, list(range(n)), batch=2):
            got[i] = value
            yielded.append(i)
            if len(got) == 2:                            # both workers busy: SIGINT to one
                os.kill(victim, signal.SIGINT)
        deadline, now = time.monotonic() + 30, {}
        while time.monotonic() < deadline:               # its nanny replaced it
            try:
                now = eng.client.run(os.getpid)
            except Exception:                            # noqa: BLE001 -- a worker leaving
                now = {}
            if len(now) == 2 and victim not in now.values():
                break
            time.sleep(0.5)
    assert sorted(yielded) == list(range(n)), f"each run once: {sorted(yielded)}"
    bad = {i: v for i, v in got.items() if not isinstance(v, tuple) or v[0] != "ok"}
    assert not bad, f"runs not ok after SIGINT to worker {victim}: {bad}"
    assert len(now) == 2 and victim not in now.values(), \
        f"the worker that got SIGINT was not replaced ({engine_mod.CLOSING_GRACE_S} s): {now}"
