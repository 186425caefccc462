"""One core for each worker thread of Taichi's CPU backend.

Taichi's CPU thread pool wakes its workers through a condition variable for every
parallel loop. Left to the scheduler, the two workers of a 2-core machine often wake on
the same core for a while, and a loop then runs at one core's speed: the 3D 21k list
build took 4.5-13 ms (median 6.3-6.8) on two unpinned threads against 8-9 ms on one;
pinned, median 4.7-5.1 ms, and the whole first second of 3D 21k PCISPH 17-19 % less
wall time (README, Performance). A C thread pool of the same design shows the same
stretches unpinned and none pinned, so it is the scheduler, not Taichi. The workers
are told apart from Taichi's other threads (compilation) by the CPU time they take in
a probe loop.

Pinning is done only where the pool has one worker per core this process may use (the
default on a machine of its own); ``TAICHI_SPH_PIN_THREADS=0`` leaves the threads as
they are.
"""

import os
import threading

import taichi as ti

PROBE_ITEMS = 4096  # items of the probe loop (8 ms a run on 2 cores), taken by the workers in chunks
PROBE_WORK = 30_000  # dependent multiply-adds per item
MAX_PROBE_RUNS = 8
MIN_PROBE_NS = 2_000_000  # CPU time each worker takes in the probe runs, at least
_pinned: list[int] = []  # the worker threads pinned by pin_cpu_workers


def pinned_workers() -> int:
    """How many worker threads ``pin_cpu_workers`` pinned (0: none), one per core."""
    return len(_pinned)


def _thread_cpu_ns() -> dict[int, int]:
    """CPU time in ns of each thread of this process."""
    out = {}
    for name in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{name}/schedstat") as f:
                out[int(name)] = int(f.read().split()[0])
        except (OSError, ValueError, IndexError):
            pass
    return out


@ti.kernel
def _probe_kernel(out: ti.template()):
    for i in range(PROBE_ITEMS):
        x = ti.cast(i, ti.f32)
        for _ in range(PROBE_WORK):
            x = x * 0.999 + 1.0
        out[i] = x


def pin_cpu_workers() -> list[int]:
    """Pin each worker thread of the CPU backend to its own core; returns the pinned
    thread ids, or [] where nothing was pinned (see the module docstring)."""
    if os.environ.get("TAICHI_SPH_PIN_THREADS", "1") == "0" or not os.path.isdir("/proc/self/task"):
        return []
    cpus = sorted(os.sched_getaffinity(0))
    n_workers = ti.lang.impl.current_cfg().cpu_max_num_threads
    if n_workers != len(cpus) or n_workers < 2:
        return []
    out = ti.field(ti.f32, PROBE_ITEMS)
    _probe_kernel(out)  # compiles it
    ti.sync()
    before, caller = _thread_cpu_ns(), threading.get_native_id()
    for _ in range(MAX_PROBE_RUNS):  # until every worker has taken its share
        _probe_kernel(out)
        ti.sync()
        after = _thread_cpu_ns()
        busy = [tid for tid, ns in after.items() if tid != caller and ns - before.get(tid, ns) >= MIN_PROBE_NS]
        if len(busy) >= n_workers:
            break
    if len(busy) != n_workers:  # not told apart: leave them
        return []
    try:
        for cpu, tid in zip(cpus, sorted(busy)):
            os.sched_setaffinity(tid, {cpu})
    except OSError:  # not allowed here, or a thread gone: leave them all to the scheduler
        for tid in busy:
            try:
                os.sched_setaffinity(tid, cpus)
            except OSError:
                pass
        return []
    _pinned[:] = sorted(busy)
    return sorted(busy)
