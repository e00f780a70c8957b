"""The benchmarks' worker pool: a list of independent tasks, or a graph of tasks that wait for others.

Every task is a module function of plain arguments (paths, dicts, a plant stamp), so a worker process of the
standard library's pool runs it as the main process does: with the same seeds and one BLAS thread, a task gives the
bits of a serial run wherever it runs (``tests/hardware/test_table_two.py``). Only the order of the work depends
on ``jobs``, never its results.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable


def run_tasks(tasks, jobs: int) -> list:
    """``[fn(*args) for fn, args in tasks]``, in ``jobs`` worker processes when ``jobs > 1``."""
    if jobs <= 1 or len(tasks) <= 1:
        return [fn(*args) for fn, args in tasks]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks))) as pool:
        futures = [pool.submit(fn, *args) for fn, args in tasks]
        return [f.result() for f in futures]


@dataclass(frozen=True)
class Task:
    """One node of a task graph: ``fn(*args)`` once every task named in ``after`` is done. ``args`` is a tuple, or
    a function of the finished tasks' results (``{key: result}``) that returns one, for a task whose arguments
    depend on what came before (the rollout fine-tuning of a grid's best point). ``cost`` orders the ready tasks:
    the costliest starts first, so the longest chain is not left for last."""

    key: str
    fn: Callable
    args: Any = ()
    after: tuple = ()
    cost: float = 0.0


def run_graph(tasks, jobs: int) -> dict:
    """Run ``tasks`` (a list of :class:`Task`), each as soon as the tasks it waits for are done, in ``jobs`` worker
    processes (in this process when ``jobs <= 1``). Returns ``{key: result}``. Keys must be unique and every
    ``after`` must name a task of the list (checked before anything runs)."""
    tasks = list(tasks)
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError(f"task keys must be unique, got {sorted(k for k in set(keys) if keys.count(k) > 1)}")
    unknown = sorted({d for t in tasks for d in t.after} - set(keys))
    if unknown:
        raise ValueError(f"tasks wait for tasks that are not in the graph: {unknown}")
    pending = sorted(tasks, key=lambda t: -t.cost)  # stable: equal costs keep the list's order
    results: dict = {}

    def next_ready():
        for t in pending:
            if all(d in results for d in t.after):
                pending.remove(t)
                return t, (t.args(results) if callable(t.args) else t.args)
        return None

    if jobs <= 1:
        while pending:
            ready = next_ready()
            if ready is None:
                raise ValueError(f"the tasks {[t.key for t in pending]} wait for each other")
            t, args = ready
            results[t.key] = t.fn(*args)
        return results
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    running = {}
    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks) or 1)) as pool:
        while pending or running:
            while len(running) < jobs and (ready := next_ready()) is not None:
                t, args = ready
                running[pool.submit(t.fn, *args)] = t.key
            if not running:
                raise ValueError(f"the tasks {[t.key for t in pending]} wait for each other")
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                results[running.pop(future)] = future.result()
    return results
