"""Prefix sums and sums in a fixed order, as ``ti.func``s that run on every backend.

``exclusive_scan`` is the counting sort's scan on the CPU (Taichi's PrefixSumExecutor
runs only on CUDA and Vulkan: ``grid.HashGrid`` uses it there). ``ordered_sum`` adds
floats in an order that does not depend on how threads are scheduled, so a sum that
steers control flow (PCISPH's mean density error against its tolerance) gives the same
run every time, on every backend.
"""

import warnings

import numpy as np
import taichi as ti

from .grid_layout import SCAN_BLOCK

CHUNK = 8  # slots a step of the one-thread scans below


@ti.func
def scan_span(src: ti.template(), dst: ti.template(), lo, hi, running):
    """dst[k] = running + sum of src[lo:k] for lo <= k < hi, on one thread; returns running
    + sum of src[lo:hi]. CHUNK slots a step, their loads before their stores: LLVM reloads
    a field's base pointer after every store it cannot prove unaliased, so a plain loop
    of one load and one store per slot runs at a fraction of the memory speed."""
    for c in range((hi - lo) // CHUNK):
        k0 = lo + c * CHUNK
        v = ti.Vector([src[k0 + k] for k in ti.static(range(CHUNK))])
        starts = ti.Vector.zero(ti.i32, CHUNK)
        for k in ti.static(range(CHUNK)):
            starts[k] = running
            running += v[k]
        for k in ti.static(range(CHUNK)):
            dst[k0 + k] = starts[k]
    for k in range(lo + (hi - lo) // CHUNK * CHUNK, hi):
        dst[k] = running
        running += src[k]
    return running


@ti.func
def clear_span(field: ti.template(), lo, hi):
    """field[lo:hi] = 0 on one thread, CHUNK stores a step (see ``scan_span``)."""
    for c in range((hi - lo) // CHUNK):
        for k in ti.static(range(CHUNK)):
            field[lo + c * CHUNK + k] = 0
    for k in range(lo + (hi - lo) // CHUNK * CHUNK, hi):
        field[k] = 0


@ti.func
def exclusive_scan(src: ti.template(), dst: ti.template(), block_sum: ti.template(), n):
    """dst[k] = sum of src[:k] for k <= n: blocks of SCAN_BLOCK scanned in parallel, the
    block sums on one thread, then each block offset in parallel."""
    n_blocks = (n + SCAN_BLOCK - 1) // SCAN_BLOCK
    for b in range(n_blocks):
        block_sum[b] = scan_span(src, dst, b * SCAN_BLOCK, ti.min((b + 1) * SCAN_BLOCK, n), 0)
    ti.loop_config(serialize=True)
    for _ in range(1):
        running = 0
        for b in range(n_blocks):
            total = block_sum[b]
            block_sum[b] = running
            running += total
        dst[n] = running
    for k in range(n):
        dst[k] += block_sum[k // SCAN_BLOCK]


def sum_block(n: int) -> int:
    """Terms per block of ``ordered_sum``: about sqrt(n), so that the parallel blocks and
    the one-thread sum over them are equally long; a power of two, at least 64."""
    b = 64
    while b * b < n:
        b *= 2
    return b


@ti.func
def ordered_sum(term: ti.template(), n, block: ti.template(), partial: ti.template()):
    """sum of term(k) for k < n in a fixed order: blocks of ``block`` terms in parallel,
    each in index order, then the block sums in order on one thread. ``partial`` holds
    at least ceil(n / block) entries."""
    n_blocks = (n + block - 1) // block
    for b in range(n_blocks):
        s = 0.0
        for k in range(b * block, ti.min((b + 1) * block, n)):
            s += term(k)
        partial[b] = s
    total = 0.0
    ti.loop_config(serialize=True)
    for b in range(n_blocks):
        total += partial[b]
    return total


def working_prefix_sum(length: int):
    """Taichi's PrefixSumExecutor for ``length`` slots, if it sums ones right on this
    backend, else None. On Vulkan it scans subgroup by subgroup and assumes their width:
    on Mesa's llvmpipe it returned 3 for the sum of a 2D dam break's 1,906 counts."""
    n = min(length, 3 * 64 * 64 + 5)  # three levels of the executor's blocks of 64
    probe = ti.field(ti.i32, n)
    probe.fill(1)
    with warnings.catch_warnings():  # its own range bounds are cast from f32: harmless, and not ours
        warnings.filterwarnings("ignore", message="Casting range_for boundary values")
        ti.algorithms.PrefixSumExecutor(n).run(probe)
    works = np.array_equal(probe.to_numpy(), np.arange(1, n + 1))
    return ti.algorithms.PrefixSumExecutor(length) if works else None
