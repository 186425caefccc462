"""Sizes of the hashed grid, without Taichi: ``grid.HashGrid`` lays itself out with
these, and ``memory`` estimates the grid's bytes with the same numbers."""

import itertools
import math

SCAN_BLOCK = 1024  # the table's size is a multiple of this (blocks of the prefix sum)
DOMAIN_MARGIN = 4  # cells of the hashing box beyond the domain on each side
# linear hash: cells along x are support / X_SPLIT wide. Candidates per neighbour in a
# 3D list fill: 3.95 at 2, 3.47 at 4 (timing in docs/performance.md); cells also split
# across x cut the candidates further but cost more in per-row work than they save.
X_SPLIT = 4
TABLE_PER_PARTICLE = 8  # most slots per particle spent to give every cell of the box its own
# Slots of a neighbour list per lattice neighbour. Fluid stays near its rest spacing: the
# most neighbours any particle had over the whole first second of the 2D 5k and 3D 21k
# dam breaks was 1.05-1.25 times the lattice count (WCSPH with its skin, PCISPH without).
# A particle with more than its list holds is not truncated, only slower (it scans cells).
LIST_PER_LATTICE_NEIGHBOR = 1.5


def cell_size(radius: float, dim: int, linear: bool) -> tuple:
    """m, the cell edge per axis: the neighbour radius, X_SPLIT times less along x with
    the linear hash (a row of cells is one slot range whose ends can then be trimmed
    to the support sphere)."""
    split = X_SPLIT if linear else 1
    return (radius / split,) + (radius,) * (dim - 1)


def box_cells(domain, cell: tuple) -> list:
    """Cells per axis of the hashing box: the domain plus DOMAIN_MARGIN cells each side."""
    return [math.ceil(L / h) + 2 * DOMAIN_MARGIN for L, h in zip(domain, cell)]


def table_size(capacity: int, box_slots: int = 0) -> int:
    """Slots: a power of two, at least twice the particles and, where that costs at most
    TABLE_PER_PARTICLE slots a particle, one per cell of the box (``box_slots``)."""
    need = max(2 * capacity, min(box_slots, TABLE_PER_PARTICLE * capacity))
    p = SCAN_BLOCK
    while p < need:
        p *= 2
    return p


def lattice_neighbors(dim: int, radius_in_spacings: float) -> int:
    """Points of the fluid's lattice (spacing 2r) within the neighbour radius of one of
    them, the sphere's surface included (a slight compression brings that shell in)."""
    k = int(radius_in_spacings) + 1
    r2_max = radius_in_spacings * radius_in_spacings * (1.0 + 1e-9)
    offsets = itertools.product(range(-k, k + 1), repeat=dim)
    return sum(1 for c in offsets if 0 < sum(a * a for a in c) <= r2_max)


def list_slots(dim: int, radius_in_spacings: float) -> int:
    """Entries of one neighbour-list row: LIST_PER_LATTICE_NEIGHBOR times the lattice
    count, plus 8 (the last entry is the fill's scratch), rounded up to 8 (aligned rows)."""
    n = math.ceil(LIST_PER_LATTICE_NEIGHBOR * lattice_neighbors(dim, radius_in_spacings)) + 8
    return max(16, (n + 7) // 8 * 8)
