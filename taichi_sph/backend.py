"""The Taichi backend: which one a run asks for, the only ``ti.init``, and whether a
display exists. ``auto`` is CUDA where a driver is present, else the CPU:
``ti.init(arch=ti.gpu)`` is no safe fallback (with no GPU it may pick software Vulkan)."""

from __future__ import annotations

import ctypes.util
import os
from pathlib import Path

from .args import InputError

ARCHES = ("auto", "cpu", "gpu", "cuda", "vulkan")


def cuda_available() -> bool:
    return ctypes.util.find_library("cuda") is not None or Path("/usr/lib/x86_64-linux-gnu/libcuda.so.1").exists()


def resolve_arch(name: str) -> str:
    if name not in ARCHES:
        raise InputError(f"--arch {name}: unknown backend (allowed: {', '.join(ARCHES)})")
    if name == "auto":
        return "cuda" if cuda_available() else "cpu"
    if name in ("gpu", "cuda") and not cuda_available():
        raise InputError(f"--arch {name}: no CUDA driver on this machine (allowed here: auto, cpu, vulkan)")
    return "cuda" if name == "gpu" else name


def init_taichi(arch: str, f64: bool = False, debug: bool = False, cpu_threads: int | None = None) -> str:
    """The only ti.init of the package; returns the arch Taichi actually runs on. The CPU
    uses Taichi's default thread count (every core) unless ``cpu_threads`` is given."""
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    import taichi as ti

    ti_arch = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}[arch]
    ti.init(
        arch=ti_arch,
        default_fp=ti.f64 if f64 else ti.f32,
        offline_cache=True,
        log_level=ti.WARN if not debug else ti.INFO,
        **({"cpu_max_num_threads": cpu_threads} if cpu_threads else {}),
    )
    actual = ti.lang.impl.current_cfg().arch  # (the public way to read the arch in use)
    actual = {ti.cpu: "cpu", ti.x64: "cpu", ti.cuda: "cuda", ti.vulkan: "vulkan"}.get(actual, str(actual))
    if actual != arch:
        raise InputError(f"--arch {arch}: backend not available here (Taichi fell back to {actual}; use --arch cpu)")
    return actual


def display_available() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
