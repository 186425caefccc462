"""Shared fixtures: one Taichi CPU runtime per test session, compiled simulations shared
per module (Taichi compiles kernels on first call; the offline cache makes later
sessions start fast). Under pytest-xdist (pyproject's addopts) each worker process keeps
its own offline cache, and the command-line runs it starts inherit it: processes that
write one cache as they exit together fail its lock ("Lock .../ticache.lock failed")."""

import os
import warnings

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
warnings.filterwarnings("ignore", message=".*getdefaultlocale.*", category=DeprecationWarning)

import pytest
import taichi as ti

_worker = os.environ.get("PYTEST_XDIST_WORKER")
if _worker:
    _cache = os.environ.get("TI_OFFLINE_CACHE_FILE_PATH") or ti.lang.impl.default_cfg().offline_cache_file_path
    os.environ["TI_OFFLINE_CACHE_FILE_PATH"] = os.path.join(_cache, f"pytest-{_worker}")
ti.init(arch=ti.cpu, default_fp=ti.f32, offline_cache=True, log_level=ti.WARN)


@pytest.fixture(scope="session")
def taichi_cpu():
    return ti
