"""The neighbour walks of ``grid.HashGrid``: over a particle's list, or over the cells
around it (a list that overflowed, the build itself, particles without lists).

A walk calls ``visit(i, j, r_ij, acc, **params)`` for each neighbour j of i: ``acc`` is
what the walk sums (a vector or a ``ti.types.struct`` of named sums), ``params`` the
visitor's named inputs (a dict literal in the calling ``ti.func``).
"""

from types import MappingProxyType

import taichi as ti

NO_PARAMS = MappingProxyType({})  # a visitor's named inputs when it takes none (read-only)


@ti.data_oriented
class NeighbourWalk:
    """Mixed into ``HashGrid``: reads its lists, sorted ids, starts and cell geometry."""

    @ti.func
    def for_each_neighbor(
        self, i, x: ti.template(), visit: ti.template(), acc: ti.template(), params: ti.template() = NO_PARAMS
    ):
        """Call ``visit(i, j, r_ij, acc, **params)`` for every neighbour j of i found at
        the last build, with r_ij = x_i - x_j from the positions ``x`` given now: ``acc``
        holds what the walk sums, ``params`` the visitor's named inputs. With padded lists
        also for the ghost (``pad_with``), which x must hold, at most pad - 1 times."""
        count = self.n_neighbors[i]
        if count <= self.max_neighbors:
            xi = x[i]
            for k in range(count):
                j = self.neighbors[i, k]
                visit(i, j, xi - x[j], acc, **params)
        else:
            self.scan_cells(i, x, visit, acc, params)  # (a static i still visits moving j only)

    @ti.func
    def scan_cells(
        self, i, x: ti.template(), visit: ti.template(), acc: ti.template(), params: ti.template() = NO_PARAMS
    ):
        """Call ``visit(i, j, r_ij, acc, **params)`` for every j != i with |x_i - x_j| <
        support."""
        if ti.static(self.linear):
            self._scan_rows(i, x, visit, acc, params)
        else:
            xi = x[i]
            c = self.cell_of(xi)
            for offset in ti.grouped(ti.ndrange(*((-1, 2),) * self.dim)):
                cc = c + offset
                s = self.hash(cc)
                self._scan_slots(i, xi, x, s, s + 1, cc, cc, visit, acc, params)

    @ti.func
    def _row_span(self, xi, c, r):
        """Row r (of ``n_rows``, the last axis fastest) of the cells around x_i's cell c:
        whether the support sphere reaches it (a row beyond the box is never reached; the
        box's edge rows reach to infinity), and its first and last cell, trimmed along x
        to where the sphere reaches."""
        lo = c
        gap2 = 0.0  # squared distance from x_i to the row, across it
        in_box = True
        for d in ti.static(range(1, self.dim)):
            lo[d] += (r // 3 ** (self.dim - 1 - d)) % 3 - 1
            h = self.cell_size[d]
            below = ti.select(lo[d] > self.cell_lo[d], lo[d] * h - xi[d], 0.0)
            above = ti.select(lo[d] < self.cell_hi[d], xi[d] - (lo[d] + 1) * h, 0.0)
            gap = ti.max(below, above, 0.0)
            gap2 += gap * gap
            in_box = in_box and self.cell_lo[d] <= lo[d] <= self.cell_hi[d]
        reached = in_box and gap2 < self.h2
        half = ti.sqrt(ti.max(self.h2 - gap2, 0.0))
        lo[0] = self._clamp_x(ti.floor((xi[0] - half) / self.cell_size[0], ti.i32))
        hi = lo
        hi[0] = self._clamp_x(ti.floor((xi[0] + half) / self.cell_size[0], ti.i32))
        return reached, lo, hi

    @ti.func
    def _scan_rows(self, i, x: ti.template(), visit: ti.template(), acc: ti.template(), params: ti.template()):
        """With the linear hash, the cells of a row along x have consecutive slots: one
        range of the sorted ids covers them (unless the row wraps the table)."""
        xi = x[i]
        c = self.cell_of(xi)
        for r in range(self.n_rows):  # not unrolled: visit is inlined once
            reached, lo, hi = self._row_span(xi, c, r)
            if reached:
                n_cells = hi[0] - lo[0] + 1
                s = self.hash(lo)
                if s + n_cells <= self.table_size:
                    self._scan_slots(i, xi, x, s, s + n_cells, lo, hi, visit, acc, params)
                else:
                    for k in range(n_cells):
                        cc = lo
                        cc[0] += k
                        t = self.hash(cc)
                        self._scan_slots(i, xi, x, t, t + 1, cc, cc, visit, acc, params)

    @ti.func
    def _clamp_x(self, c):
        return ti.min(ti.max(c, self.cell_lo[0]), self.cell_hi[0])

    @ti.func
    def _scan_slots(
        self, i, xi, x: ti.template(), s0, s1, lo, hi, visit: ti.template(), acc: ti.template(), params: ti.template()
    ):
        """Visit the particles of slots s0..s1-1 that lie in cells lo..hi (inclusive box)."""
        for k in range(self.start[s0], self.start[s1]):
            j = self.sorted_id[k]
            r_ij = xi - x[j]
            if r_ij.norm_sqr() < self.h2 and j != i:
                in_box = True
                if ti.static(not self.distinct_slots):
                    cj = self.cell[j]
                    in_box = all(cj >= lo) and all(cj <= hi)
                if in_box and (i < self.n_moving[None] or j < self.n_moving[None]):
                    visit(i, j, r_ij, acc, **params)
