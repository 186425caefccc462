"""Shared fixtures: one Taichi CPU runtime per test session, compiled simulations shared
per module (Taichi compiles kernels on first call; the offline cache makes later
sessions start fast)."""

import os
import warnings

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
warnings.filterwarnings("ignore", message=".*getdefaultlocale.*", category=DeprecationWarning)

import pytest
import taichi as ti

ti.init(arch=ti.cpu, default_fp=ti.f32, offline_cache=True, log_level=ti.WARN)

from taichi_sph.threads import pin_cpu_workers  # as the command line does (cli.init_taichi)

pin_cpu_workers()


@pytest.fixture(scope="session")
def taichi_cpu():
    return ti
