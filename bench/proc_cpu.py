"""CPU time of benchmarked processes from ``/proc`` (Linux): of a process, of its tree, of each thread by name.

Shared by the benches that attribute a service's CPU to its threads (``bench/records.py``, ``bench/flood.py``).
"""
from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

TICKS = os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _stat_cpu_s(stat: Path) -> float:
    """utime + stime of a ``/proc`` ``stat`` file, s."""
    fields = stat.read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def proc_cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` alone, s (0 if it is gone)."""
    try:
        return _stat_cpu_s(Path(f"/proc/{pid}/stat"))
    except OSError:
        return 0.0


def _task_cpu_s(task: Path) -> float:
    """A thread's CPU s: ``schedstat``'s run time in ns (``stat``'s clock ticks round each of Rerun's ~600
    threads, each under a tick, down to nothing: 0.04 cores went unseen), else ``stat``."""
    try:
        return int((task / "schedstat").read_text().split()[0]) / 1e9
    except (OSError, ValueError, IndexError):
        return _stat_cpu_s(task / "stat")


def _tree(pid: int, descendants: bool = True) -> Iterator[int]:
    """``pid`` and (unless ``descendants`` is False) its live descendants."""
    todo = [pid]
    while todo:
        p = todo.pop()
        yield p
        if descendants:
            todo += _children(p)


def thread_cpu_s(pid: int, descendants: bool = True) -> dict[str, float]:
    """CPU s of each thread of ``pid`` (and of its live descendants, named ``child:...``), summed by thread name
    without its digits (``tokio-runtime-w``, ``recorder``, ``rerun-worker``, Zenoh's ``rx``, ``glider``: threads
    without a name of their own, the event loop's among them): where a process tree's CPU goes."""
    out: dict[str, float] = {}
    for p in _tree(pid, descendants):
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                name = re.sub(r"[-_:.#]?\d+$", "", (task / "comm").read_text().strip()) or "?"
                cpu = _task_cpu_s(task)
            except OSError:
                continue
            if p != pid:
                name = f"child:{name}"
            out[name] = out.get(name, 0.0) + cpu
    return out


def tree_cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` and its live descendants, s."""
    return sum(proc_cpu_s(p) for p in _tree(pid))
