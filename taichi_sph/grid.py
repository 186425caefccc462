"""Hashed uniform grid rebuilt each step by a counting sort, and the ONE neighbour loop.

Cells have the support radius as edge, so neighbours of a particle lie in the 3^dim
cells around its own. A cell maps to one of ``table_size`` slots by a spatial hash
(Teschner et al. 2003, "Optimized spatial hashing"); the table is sized from the
particle count. Particles of two cells that share a slot are told apart by the cell
coordinates stored per particle, so no neighbour is visited twice.

The grid takes positions as an argument and knows nothing of particle state: PCISPH
queries it with predicted positions.
"""


import taichi as ti

SCAN_BLOCK = 1024
HASH_PRIMES = (73856093, 19349663, 83492791)


def _next_pow2(n: int) -> int:
    p = SCAN_BLOCK
    while p < n:
        p *= 2
    return p


@ti.data_oriented
class HashGrid:
    def __init__(self, capacity: int, dim: int, support: float, deterministic: bool = True):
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
        """Counting sort of particles 0..n-1 by the slot of their cell."""
        self._count(x, n)
        self._scan()
        self._scatter(n)

    @ti.kernel
    def _count(self, x: ti.template(), n: ti.i32):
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

    @ti.func
    def _count_one(self, x: ti.template(), i):
        c = self.cell_of(x[i])
        s = self.hash(c)
        self.cell[i] = c
        self.slot[i] = s
        self.rank[i] = ti.atomic_add(self.count[s], 1)

    @ti.kernel
    def _scan(self):
        """Exclusive prefix sum of count into start; runs on every backend."""
        for b in range(self.n_blocks):  # parallel over blocks, serial inside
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

    @ti.kernel
    def _scatter(self, n: ti.i32):
        for i in range(n):
            self.sorted_id[self.start[self.slot[i]] + self.rank[i]] = i

    @ti.func
    def for_each_neighbor(self, i, x: ti.template(), visit: ti.template(), acc: ti.template()):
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
