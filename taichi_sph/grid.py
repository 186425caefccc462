"""Hashed uniform grid rebuilt each step by a counting sort, and the ONE neighbour loop.

Cells have the support radius as edge, so neighbours of a particle lie in the 3^dim
cells around its own. A cell maps to one of ``table_size`` slots by a spatial hash
(Teschner et al. 2003, "Optimized spatial hashing"); the table is sized from the
particle count. Particles of two cells that share a slot are told apart by the cell
coordinates stored per particle, so no neighbour is visited twice.

After the sort, each particle's neighbours within the support are written once into a
list of ``max_neighbors`` slots, so every later pass of the step (and each PCISPH
iteration) walks a short list instead of 3^dim cells. A particle with more neighbours
than slots is never truncated: its passes scan the cells instead.

The grid takes positions as an argument and knows nothing of particle state: PCISPH
evaluates its predicted densities at predicted positions over the lists built from the
positions at the start of the step (Solenthaler & Pajarola 2009, sec. 3).
"""


import numpy as np
import taichi as ti

SCAN_BLOCK = 1024
HASH_PRIMES = (73856093, 19349663, 83492791)


def _next_pow2(n: int) -> int:
    p = SCAN_BLOCK
    while p < n:
        p *= 2
    return p


def lattice_neighbors(dim: int, support_in_spacings: float) -> int:
    """Neighbours within the support of a particle on a full lattice (self excluded)."""
    k = int(support_in_spacings) + 1
    axes = np.meshgrid(*[np.arange(-k, k + 1)] * dim, indexing="ij")
    r2 = sum(a.astype(float) ** 2 for a in axes)
    return int(np.count_nonzero((r2 > 0) & (r2 < support_in_spacings**2)))


def list_capacity(dim: int, support_in_spacings: float) -> int:
    """Slots per particle: three times the lattice count (compressed splashes, walls)."""
    n = 3 * lattice_neighbors(dim, support_in_spacings) + 8
    return max(16, (n + 7) // 8 * 8)


@ti.data_oriented
class HashGrid:
    def __init__(self, capacity: int, dim: int, support: float, deterministic: bool = True, max_neighbors: int = 32):
        self.dim, self.capacity = dim, capacity
        self.cell_size = support
        self.h2 = support * support
        self.table_size = _next_pow2(2 * capacity)
        self.n_blocks = self.table_size // SCAN_BLOCK
        self.deterministic = deterministic
        self.count = ti.field(ti.i32, self.table_size)
        self.start = ti.field(ti.i32, self.table_size + 1)
        self.block_sum = ti.field(ti.i32, self.n_blocks)
        self.cell = ti.Vector.field(dim, ti.i32, capacity)  # cell of each particle at build
        self.slot = ti.field(ti.i32, capacity)
        self.rank = ti.field(ti.i32, capacity)  # position of a particle within its slot
        self.sorted_id = ti.field(ti.i32, capacity)  # particle ids ordered by slot
        self.max_neighbors = max_neighbors
        self.n_neighbors = ti.field(ti.i32, capacity)  # true count, may exceed max_neighbors
        self.neighbors = ti.field(ti.i32, (capacity, max_neighbors))
        self.most_neighbors = 0  # largest count at the last build

    @ti.func
    def cell_of(self, x):
        return ti.floor(x / self.cell_size, ti.i32)

    @ti.func
    def hash(self, c):
        key = 0
        for d in ti.static(range(self.dim)):
            key ^= c[d] * HASH_PRIMES[d]
        return key & (self.table_size - 1)

    def build(self, x, n: int) -> None:
        """Counting sort of particles 0..n-1 by the slot of their cell, then the lists."""
        self.most_neighbors = int(self._build(x, n))

    @ti.kernel
    def _build(self, x: ti.template(), n: ti.i32) -> ti.i32:
        for s in self.count:
            self.count[s] = 0
        # Serialised on request: the within-slot rank then does not depend on thread
        # timing, so neighbour sums run in the same order and runs are bit-identical.
        if ti.static(self.deterministic):
            ti.loop_config(serialize=True)
            for i in range(n):
                self._count_one(x, i)
        else:
            for i in range(n):
                self._count_one(x, i)
        # exclusive prefix sum of count into start, parallel over blocks (runs on every backend)
        for b in range(self.n_blocks):
            total = 0
            for k in range(SCAN_BLOCK):
                s = b * SCAN_BLOCK + k
                self.start[s] = total
                total += self.count[s]
            self.block_sum[b] = total
        ti.loop_config(serialize=True)
        for b in range(self.n_blocks):  # a few hundred block sums at most
            if b == 0:
                self.start[self.table_size] = 0
            running = self.start[self.table_size]
            self.start[self.table_size] = running + self.block_sum[b]
            self.block_sum[b] = running
        for s in range(self.table_size):
            self.start[s] += self.block_sum[s // SCAN_BLOCK]
        for i in range(n):
            self.sorted_id[self.start[self.slot[i]] + self.rank[i]] = i
        most = 0
        for i in range(n):
            acc = ti.Vector([0, i])
            self.scan_cells(i, x, self._visit_fill, acc)
            self.n_neighbors[i] = acc[0]
            ti.atomic_max(most, acc[0])
        return most

    @ti.func
    def _count_one(self, x: ti.template(), i):
        c = self.cell_of(x[i])
        s = self.hash(c)
        self.cell[i] = c
        self.slot[i] = s
        self.rank[i] = ti.atomic_add(self.count[s], 1)

    @ti.func
    def _visit_fill(self, i, j, r_ij, acc: ti.template()):
        if acc[0] < self.max_neighbors:
            self.neighbors[acc[1], acc[0]] = j
        acc[0] += 1

    @ti.func
    def for_each_neighbor(self, i, x: ti.template(), visit: ti.template(), acc: ti.template()):
        """Call ``visit(i, j, r_ij, acc)`` for every neighbour j of i found at the last
        build, with r_ij = x_i - x_j from the positions ``x`` given now."""
        count = self.n_neighbors[i]
        if count <= self.max_neighbors:
            xi = x[i]
            for k in range(count):
                j = self.neighbors[i, k]
                visit(i, j, xi - x[j], acc)
        else:
            self.scan_cells(i, x, visit, acc)

    @ti.func
    def scan_cells(self, i, x: ti.template(), visit: ti.template(), acc: ti.template()):
        """Call ``visit(i, j, r_ij, acc)`` for every j != i with |x_i - x_j| < support."""
        xi = x[i]
        c = self.cell_of(xi)
        for offset in ti.grouped(ti.ndrange(*((-1, 2),) * self.dim)):
            cc = c + offset
            s = self.hash(cc)
            for k in range(self.start[s], self.start[s + 1]):
                j = self.sorted_id[k]
                if j != i and all(self.cell[j] == cc):
                    r_ij = xi - x[j]
                    if r_ij.norm_sqr() < self.h2:
                        visit(i, j, r_ij, acc)
