"""benchmarks.taskgraph: a task starts only after the tasks it waits for, with their results; the pool returns what
the serial loop does; a malformed graph is refused before anything runs."""

import os

import pytest

from benchmarks.taskgraph import Task, run_graph, run_tasks


def stamp(path, text, *inputs):
    """Append ``text`` to the log at ``path`` (the order the tasks ran in) and return it with its inputs."""
    with open(path, "a") as f:
        f.write(text + "\n")
    return (text, os.getpid(), *inputs)


def graph(log):
    return [Task("a", stamp, (log, "a"), cost=1.0),
            Task("b", stamp, (log, "b"), cost=5.0),
            Task("c", stamp, lambda r: (log, "c", r["a"][0], r["b"][0]), ("a", "b"), cost=9.0),
            Task("d", stamp, lambda r: (log, "d", r["c"][2:]), ("c",))]


@pytest.mark.parametrize("jobs", [1, 2])
def test_every_task_runs_after_what_it_waits_for_with_its_results(tmp_path, jobs):
    log = tmp_path / "log.txt"
    done = run_graph(graph(log), jobs)
    order = log.read_text().split()
    assert sorted(order) == ["a", "b", "c", "d"]
    assert order.index("c") > max(order.index("a"), order.index("b")) and order[-1] == "d"
    assert done["c"][2:] == ("a", "b") and done["d"][2] == ("a", "b")
    if jobs == 1:
        assert order == ["b", "a", "c", "d"]  # the costliest ready task first
        assert {r[1] for r in done.values()} == {os.getpid()}
    else:
        assert os.getpid() not in {r[1] for r in done.values()}  # in worker processes


def test_the_pool_gives_the_serial_results(tmp_path):
    serial = run_graph(graph(tmp_path / "one.txt"), 1)
    pooled = run_graph(graph(tmp_path / "one.txt"), 2)
    assert {k: (v[0], *v[2:]) for k, v in serial.items()} == {k: (v[0], *v[2:]) for k, v in pooled.items()}
    assert [r[0] for r in run_tasks([(stamp, (tmp_path / "t.txt", str(i))) for i in range(3)], 2)] == ["0", "1", "2"]


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_malformed_graph_is_refused_before_anything_runs(tmp_path, jobs):
    log = tmp_path / "log.txt"
    with pytest.raises(ValueError, match="unique.*'a'"):
        run_graph([Task("a", stamp, (log, "a")), Task("a", stamp, (log, "a"))], jobs)
    with pytest.raises(ValueError, match="not in the graph.*'z'"):
        run_graph([Task("a", stamp, (log, "a"), ("z",))], jobs)
    assert not log.exists()
    with pytest.raises(ValueError, match="wait for each other"):
        run_graph([Task("a", stamp, (log, "a"), ("b",)), Task("b", stamp, (log, "b"), ("a",))], jobs)
