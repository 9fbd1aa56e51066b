"""A worker that dies in the middle of a batch of several runs (issue #28 A2): every run of
that batch is rerun, not only the one that killed it (real LocalCluster, real worker
processes, no mocks).

The runs before the killer finished inside the dead worker and their results died with it;
the runs after it never started.  orchestrator/studies/engine.py reruns the batch once
(dask's allowed-failures), then each of its runs alone: the killer is reported as
KilledWorker, every other run with its own result.
Planted: ``singly.extend(indices[1:])`` in ``Engine.as_completed`` (the batch's first run
is not rerun), ``out = [(i, err, math.nan) for i in indices]`` (no run is rerun), and
no ``fut.release()`` after a task's result is gathered (run 1 runs a fourth time: 4 of 4).
"""
import os
import sys

KILLER = 2          # the middle run of a batch of five


def _run(item):
    """Note the attempt (one line per attempt: index and pid), then: the killer run kills
    its worker process, every other run returns 10 times its index."""
    index, path = item
    with open(path, "a") as f:
        f.write(f"{index} {os.getpid()}\n")
    if index == KILLER:
        os._exit(3)
    return 10 * index


def test_every_run_of_a_batch_whose_worker_died_is_rerun(tmp_path):
    import cloudpickle
    from distributed import KilledWorker
    from orchestrator.studies.engine import Engine
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # workers need not import tests
    attempts = tmp_path / "attempts.txt"
    items = [(i, str(attempts)) for i in range(5)]
    with Engine(workers=1) as eng:
        got = list(eng.as_completed(_run, items, batch=5))
        assert eng.stats["largest_batch"] == 5          # the five went in one task
    indices = [i for i, _ in got]
    assert sorted(indices) == list(range(5)), f"each run once: {indices}"
    values = dict(got)
    assert isinstance(values[KILLER], KilledWorker), values[KILLER]
    assert {i: values[i] for i in (0, 1, 3, 4)} == {0: 0, 1: 10, 3: 30, 4: 40}, values
    lines = [line.split() for line in attempts.read_text().splitlines()]
    tries = {i: sum(1 for k, _ in lines if int(k) == i) for i in range(5)}
    # the batch twice (runs 0 and 1 finish, run 2 kills), then each run alone: 0 and 1
    # three times (a fourth would be a gathered result the engine still held when the
    # killer took its worker down: dask recomputes a lost result a client holds), the
    # killer twice in the batch and twice alone, 3 and 4 once (never reached before)
    assert tries[0] == 3 and tries[1] == 3, tries
    assert (tries[2], tries[3], tries[4]) == (4, 1, 1), tries
    killer_pids = [pid for k, pid in lines if int(k) == KILLER]
    assert len(set(killer_pids)) == 4               # each death took a worker process
