"""The CPU backend's worker threads, one per core (taichi_sph/threads.py)."""

import os
import threading

import taichi as ti

from taichi_sph import threads


def _affinity(tid):
    return os.sched_getaffinity(tid)


def test_each_worker_gets_its_own_core(taichi_cpu):
    cpus = sorted(os.sched_getaffinity(0))
    n_workers = ti.lang.impl.current_cfg().cpu_max_num_threads
    if len(cpus) < 2 or n_workers != len(cpus):  # not one worker per usable core: left alone by design
        assert threads.pin_cpu_workers() == []
        return
    caller = set(_affinity(threading.get_native_id()))
    pinned = threads.pin_cpu_workers()
    assert len(pinned) == n_workers
    assert threading.get_native_id() not in pinned
    assert sorted(next(iter(_affinity(t))) for t in pinned) == cpus  # one core each, all of them
    assert all(len(_affinity(t)) == 1 for t in pinned)
    assert set(_affinity(threading.get_native_id())) == caller  # the Python thread is left free
    assert threads.pin_cpu_workers() == pinned  # again: the same threads found and kept


def test_opt_out_leaves_threads_alone(taichi_cpu, monkeypatch):
    monkeypatch.setenv("TAICHI_SPH_PIN_THREADS", "0")
    assert threads.pin_cpu_workers() == []
