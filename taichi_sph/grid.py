"""Hashed uniform grid rebuilt each step by a counting sort, and the ONE neighbour loop.

Cells have the support radius as edge (a quarter of that along x with the linear hash),
so neighbours of a particle lie in the rows of cells around its own. A cell maps to one
of ``table_size`` slots (a power of two, at least twice the particle count and, with a
domain, up to 8 per particle so that every cell of its box has one) by a spatial hash.
With a known domain (the tank) the hash is the cell's index in a box around it, x
fastest, modulo the table size: cells close in space get close slots, so particles
reordered by slot are ordered in space (``compute_order``). A particle outside the box
counts as in the nearest edge cell, whose extent is taken as unbounded. When the box
has no more cells than the table has slots (every shipped scene), no two cells share a
slot. Otherwise, and without a domain (Teschner et al.'s 2003 prime XOR hash), the
particles of two cells sharing a slot are told apart by cell coordinates stored per
particle, so no neighbour is visited twice.

After the sort, each particle's neighbours within the grid's radius are written once
into a list of ``max_neighbors`` slots, so every later pass of the step (and each PCISPH
iteration) walks a short list instead of 3^dim cells. The radius is the support, or the
support plus a skin (Verlet lists): a solver then keeps the lists for as long as no
particle has moved more than half the skin since the build (``track_motion`` keeps the
positions of the build), so they still hold every pair within the support. A particle
with more neighbours than slots is never truncated: its passes scan the cells instead.
The loop that fills a list also hands it, still in cache, to the caller's per-particle
hook (the solvers' density).

The sort is a counting sort on every backend: count particles per slot (atomics), an
exclusive scan of the counts (Taichi's PrefixSumExecutor on GPUs, ``scan.exclusive_scan``
on the CPU), a scatter into slot order, then each slot's few entries put in particle
order, so that neighbour lists, and every sum over them, come out the same whatever the
threads' timing: runs are bit-identical. A small table on the CPU is sorted on one
thread (``SERIAL_SORT_MAX``), whose count is in particle order already.

On the CPU, LLVM runs a list loop LIST_PAD pairs at a time in SIMD lanes and the rest
one by one; a caller that gives a ``pad_with`` id (the particle state's ghost: massless,
far away) gets each list padded with it to a whole number of LIST_PAD, so no pair runs
alone. The padded length is what ``n_neighbors`` holds and the loops run over; a list
whose padding would not fit its row keeps its true length.

The grid takes positions as an argument and knows nothing of particle state: PCISPH
evaluates its predicted densities at predicted positions over the lists built from the
positions at the start of the step (Solenthaler & Pajarola 2009, sec. 3).
"""

import math

import numpy as np
import taichi as ti

from .grid_layout import DOMAIN_MARGIN, SCAN_BLOCK, box_cells, cell_size, table_size
from .grid_walk import NeighbourWalk
from .scan import clear_span, exclusive_scan, scan_span, working_prefix_sum

HASH_PRIMES = (73856093, 19349663, 83492791)
# Table slots up to which the CPU sorts on one thread: a parallel loop costs a thread-pool
# wake-up, which outweighs counting a few hundred thousand particles serially.
SERIAL_SORT_MAX = 1 << 22
# Particles up to which the CPU runs every per-particle pass on one thread, for the same
# reason (docs/performance.md has the measurement).
SERIAL_PASSES_MAX = 12_000
LIST_PAD = 8  # f32 lanes of the CPU's AVX2 vectors, the width LLVM gives the list loops


@ti.data_oriented
class HashGrid(NeighbourWalk):
    def __init__(
        self,
        capacity: int,
        dim: int,
        radius: float,
        list_slots: int = 32,
        domain=None,
        track_motion: bool = False,
        pad_with: int | None = None,
    ):
        self.dim, self.capacity = dim, capacity
        self.h2 = radius * radius  # the neighbour radius: the support, plus the solver's skin
        self.linear = domain is not None
        self.n_rows = 3 ** (dim - 1)  # rows of cells along x around a particle's cell
        self.cell_size = cell_size(radius, dim, self.linear)  # m, edge per axis
        cells = box_cells(domain, self.cell_size) if self.linear else [0]
        self.table_size = table_size(capacity, math.prod(cells))
        self.n_blocks = self.table_size // SCAN_BLOCK
        self.count = ti.field(ti.i32, self.table_size)
        self.start = ti.field(ti.i32, self.table_size + 1)
        self.block_sum = ti.field(ti.i32, self.n_blocks)
        self.slot = ti.field(ti.i32, capacity)
        self.rank = ti.field(ti.i32, capacity)  # position of a particle within its slot
        self.sorted_id = ti.field(ti.i32, capacity)  # particle ids ordered by slot
        # A list row has list_slots entries (a multiple of 8 keeps rows aligned): the last
        # is the branch-free fill's scratch, written past a full list.
        self.list_slots = list_slots
        self.max_neighbors = list_slots - 1
        # the length passes loop over (the true count, padded: _pad_list); a list that
        # overflowed its row holds the true count, above max_neighbors
        self.n_neighbors = ti.field(ti.i32, capacity)
        self.neighbors = ti.field(ti.i32, (capacity, list_slots))
        self.most = ti.field(ti.i32, ())  # largest neighbour count at the last build
        self.last_n = capacity
        self.n_moving = ti.field(ti.i32, ())  # ids from here on are static (walls)
        # static particles with a moving neighbour at the last build, the first n_near_static
        # (in first-touch order): a pass over walls need visit only these
        self.near_static = ti.field(ti.i32, max(capacity, 1))
        self.n_near_static = ti.field(ti.i32, ())
        self.on_cpu = on_cpu = ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
        self.serial_sort = on_cpu and self.table_size <= SERIAL_SORT_MAX
        # GPUs scan with Taichi's executor (kernels of its own, between count and scatter)
        # where it sums right, else with ``exclusive_scan`` inside the count's kernel
        self.prefix_sum = None if on_cpu else working_prefix_sum(self.table_size)
        self.gpu_scan = self.prefix_sum is not None
        self.serial_passes = on_cpu and capacity <= SERIAL_PASSES_MAX  # see SERIAL_PASSES_MAX
        # lists padded to whole SIMD widths with this id (see the module docstring); GPU
        # threads walk their lists one pair at a time, so they get none
        self.pad = LIST_PAD if on_cpu and pad_with is not None else 1
        self.pad_id = pad_with if pad_with is not None else -1
        self.distinct_slots = False  # whether no two cells share a slot
        if self.linear:
            self.strides = tuple(int(np.prod(cells[:d])) for d in range(dim))
            self.cell_lo = (-DOMAIN_MARGIN,) * dim  # first and last cell of the box per axis
            self.cell_hi = tuple(c - DOMAIN_MARGIN - 1 for c in cells)
            self.distinct_slots = int(np.prod(cells)) <= self.table_size
        if self.distinct_slots:
            self.sorted_x = ti.Vector.field(dim, float, capacity)  # positions in slot order at the build
        else:
            self.cell = ti.Vector.field(dim, ti.i32, capacity)  # cell of each particle at build
        self.track_motion = track_motion
        if track_motion:
            self.x_built = ti.Vector.field(dim, float, capacity)  # positions at the last build, by id
        self.flag = ti.field(ti.i32, capacity)
        self.flag_start = ti.field(ti.i32, capacity + 1)
        self.flag_block_sum = ti.field(ti.i32, max(1, -(-capacity // SCAN_BLOCK)))
        self.order = ti.field(ti.i32, capacity)  # see compute_order()

    @ti.func
    def cell_of(self, x):
        c = ti.Vector.zero(ti.i32, self.dim)
        for d in ti.static(range(self.dim)):
            c[d] = ti.floor(x[d] / self.cell_size[d], ti.i32)
            if ti.static(self.linear):  # outside the box: its edge cell
                c[d] = ti.min(ti.max(c[d], self.cell_lo[d]), self.cell_hi[d])
        return c

    @ti.func
    def hash(self, c):
        key = 0
        if ti.static(self.linear):
            for d in ti.static(range(self.dim)):
                key += (c[d] + DOMAIN_MARGIN) * self.strides[d]
        else:
            for d in ti.static(range(self.dim)):
                key ^= c[d] * HASH_PRIMES[d]
        return key & (self.table_size - 1)

    def build(self, x, n: int, n_moving: int | None = None) -> None:
        """Counting sort of particles 0..n-1 by the slot of their cell, then the lists.

        Particles from ``n_moving`` on are static (walls): they need only their moving
        neighbours, so their lists are the moving particles' lists transposed, not a
        second scan of the cells. Solvers call ``sort`` and then ``lists_pass`` inside
        their own kernel, which computes each density as its list is written."""
        n_moving = n if n_moving is None else n_moving
        self.sort(x, n, n_moving)
        self._lists(x, n, n_moving)

    def sort(self, x, n: int, n_moving: int) -> None:
        """Slot and within-slot rank of particles 0..n-1, and the slots' starts: the
        count (``_count``), then the scan where it runs apart from the count (GPUs)."""
        self.last_n = n
        self._count(x, n, n_moving)
        if self.gpu_scan:
            self.prefix_sum.run(self.count)  # inclusive, in place: lists_pass reads it as the starts

    @property
    def most_neighbors(self) -> int:
        """The largest neighbour count at the last build (lists hold ``max_neighbors``)."""
        return int(self.most[None])

    @ti.kernel
    def _lists(self, x: ti.template(), n: ti.i32, n_moving: ti.i32):
        self.lists_pass(x, n, n_moving, self.no_hook)

    @ti.func
    def no_hook(self, i):
        pass

    @ti.kernel
    def _count(self, x: ti.template(), n: ti.i32, n_moving: ti.i32):
        """Each particle's slot and its rank among the particles of its slot, counted
        with atomics; on the CPU also the exclusive scan of the counts into ``start``."""
        self.n_moving[None] = n_moving
        self.n_near_static[None] = 0
        if ti.static(self.serial_sort):
            ti.loop_config(serialize=True)
            for _ in range(1):
                clear_span(self.count, 0, self.table_size)
                for i in range(n):
                    self._count_one(x, i)
                self.start[self.table_size] = scan_span(self.count, self.start, 0, self.table_size, 0)
        else:
            for s in range(self.table_size):
                self.count[s] = 0
            for i in range(n):
                self._count_one(x, i)
            if ti.static(not self.gpu_scan):
                exclusive_scan(self.count, self.start, self.block_sum, self.table_size)

    @ti.func
    def lists_pass(self, x: ti.template(), n, n_moving, on_list: ti.template()):
        """After ``sort``: particles into slot order, then for each moving particle i its
        list, the walls in it told (transposition), and ``on_list(i)``; last, each wall's
        list put in order."""
        if ti.static(self.gpu_scan):
            for s in range(self.table_size):  # the executor's inclusive sums are the next slot's start
                self.start[s + 1] = self.count[s]
        self.scatter_pass(x, n, n_moving)
        if ti.static(not self.serial_sort):
            self.order_slots(x, n)
        self.most[None] = self.fill_pass(x, n, n_moving, on_list)
        if ti.static(not self.serial_passes):  # (one thread appended in order already)
            self.order_static_lists()

    @ti.func
    def order_slots(self, x: ti.template(), n):
        """Each slot's entries in particle order, as a count on one thread leaves them
        (the parallel count's ranks follow the threads' timing), then the positions in
        slot order."""
        for s in range(self.table_size):
            lo, hi = self.start[s], self.start[s + 1]
            for k in range(lo + 1, hi):
                key = self.sorted_id[k]
                q = k - 1
                while q >= lo and self.sorted_id[q] > key:
                    self.sorted_id[q + 1] = self.sorted_id[q]
                    q -= 1
                self.sorted_id[q + 1] = key
        if ti.static(self.distinct_slots):
            for k in range(n):
                self.sorted_x[k] = x[self.sorted_id[k]]

    @ti.func
    def scatter_pass(self, x: ti.template(), n, n_moving):
        """Particles 0..n-1 into their sorted places (static ones' lists emptied)."""
        ti.loop_config(serialize=self.serial_passes)
        for i in range(n):
            k = self.start[self.slot[i]] + self.rank[i]
            self.sorted_id[k] = i
            if ti.static(self.distinct_slots and self.serial_sort):  # (else order_slots gathers them)
                self.sorted_x[k] = x[i]
            if ti.static(self.track_motion):
                self.x_built[i] = x[i]
            if i >= n_moving:
                self.n_neighbors[i] = 0

    @ti.func
    def fill_pass(self, x: ti.template(), n, n_moving, on_list: ti.template()):
        """The lists of the moving particles, told to their static neighbours, and
        ``on_list(i)``; returns the largest neighbour count."""
        most = 0
        ti.loop_config(serialize=self.serial_passes)
        for i in range(n_moving):
            count = self._fill_list(i, x)
            self.n_neighbors[i] = self._pad_list(i, count)
            ti.atomic_max(most, count)
            if n_moving < n:
                self._tell_static(i, x, count, n_moving)
            on_list(i)
        return most

    @ti.func
    def order_static_lists(self):
        """Sort the lists of the walls in near_static: appended by several threads, their
        order would depend on timing, and the sums over them with it."""
        ti.loop_config(serialize=self.serial_passes)
        for w in range(self.n_near_static[None]):
            b = self.near_static[w]
            m = ti.min(self.n_neighbors[b], self.max_neighbors)
            for k in range(1, m):
                key = self.neighbors[b, k]
                q = k - 1
                while q >= 0 and self.neighbors[b, q] > key:
                    self.neighbors[b, q + 1] = self.neighbors[b, q]
                    q -= 1
                self.neighbors[b, q + 1] = key

    @ti.func
    def _pad_list(self, i, count):
        """The length i's passes loop over: ``count`` padded with ``pad_id`` to a whole
        number of ``pad``, where that fits before the fill's scratch slot."""
        length = count
        if ti.static(self.pad > 1):
            padded = (count + self.pad - 1) // self.pad * self.pad
            if padded <= self.max_neighbors:
                for k in range(count, padded):
                    self.neighbors[i, k] = self.pad_id
                length = padded
        return length

    @ti.func
    def _tell_static(self, i, x: ti.template(), count, n_moving):
        """Append moving i to the list of each static neighbour (transposition), from
        i's list just written (no positions read), or from the cells if it overflowed."""
        if count <= self.max_neighbors:
            for k in range(count):
                j = self.neighbors[i, k]
                if j >= n_moving:
                    self._append_to_static(j, i)
        else:
            self.scan_cells(i, x, self._visit_transpose, None, {"n_moving": n_moving})

    @ti.func
    def _visit_transpose(self, i, j, r_ij, acc: ti.template(), n_moving):
        if j >= n_moving:
            self._append_to_static(j, i)

    @ti.func
    def _append_to_static(self, j, i):
        k = ti.atomic_add(self.n_neighbors[j], 1)
        if k < self.max_neighbors:
            self.neighbors[j, k] = i
        if k == 0:
            self.near_static[ti.atomic_add(self.n_near_static[None], 1)] = j

    @ti.func
    def moved_sq(self, i, x: ti.template()):
        """|x_i - x_i at the last build|^2 (with ``track_motion``)."""
        return (x[i] - self.x_built[i]).norm_sqr()

    def compute_order(self, lo: int, hi: int) -> None:
        """``order[k]``, k < hi - lo: the ids lo..hi-1 in slot order (at the last build)."""
        self._order(lo, hi, self.last_n)

    @ti.kernel
    def _order(self, lo: ti.i32, hi: ti.i32, n: ti.i32):
        for k in range(n):
            j = self.sorted_id[k]
            self.flag[k] = 1 if lo <= j < hi else 0
        exclusive_scan(self.flag, self.flag_start, self.flag_block_sum, n)
        for k in range(n):
            if self.flag[k]:
                self.order[self.flag_start[k]] = self.sorted_id[k] - lo

    @ti.func
    def _count_one(self, x: ti.template(), i):
        c = self.cell_of(x[i])
        s = self.hash(c)
        if ti.static(not self.distinct_slots):
            self.cell[i] = c
        self.slot[i] = s
        self.rank[i] = ti.atomic_add(self.count[s], 1)

    @ti.func
    def _fill_list(self, i, x: ti.template()):
        """Write i's neighbours into its list; returns their number (may exceed the slots)."""
        count = 0
        if ti.static(self.distinct_slots):
            count = self._fill_rows(i, x[i])
        else:
            acc = ti.Vector([0])  # the count
            self.scan_cells(i, x, self._visit_fill, acc)
            count = acc[0]
        return count

    @ti.func
    def _fill_rows(self, i, xi):
        """With distinct slots (no cell test needed): first the sorted-id range of every
        row (``_row_span``), then the candidates of each range, read in slot order from
        ``sorted_x``. The ranges are looked up before the first candidate, which keeps
        their loads off the path that restarts after each row's mispredicted loop exit;
        rows are loops, not unrolled (unrolled, a 3D kernel takes about twice as long to
        compile). Branch-free: every candidate is written at the list's end, which
        advances only for a neighbour, so a disordered fluid mispredicts no branch."""
        c = self.cell_of(xi)
        k0 = ti.Vector([0] * self.n_rows)
        k1 = ti.Vector([0] * self.n_rows)
        for r in range(self.n_rows):
            reached, lo, hi = self._row_span(xi, c, r)
            if reached:
                s = self.hash(lo)
                k0[r], k1[r] = self.start[s], self.start[s + hi[0] - lo[0] + 1]
        count = 0
        for r in range(self.n_rows):
            for k in range(k0[r], k1[r]):
                j = self.sorted_id[k]
                near = ti.select((xi - self.sorted_x[k]).norm_sqr() < self.h2, 1, 0) & ti.select(j != i, 1, 0)
                # past a full list, into the scratch slot (an overfull list is not read: its particle scans cells)
                self.neighbors[i, ti.min(count, self.max_neighbors)] = j
                count += near
        return count

    @ti.func
    def _visit_fill(self, i, j, r_ij, acc: ti.template()):
        if acc[0] < self.max_neighbors:
            self.neighbors[i, acc[0]] = j
        acc[0] += 1
