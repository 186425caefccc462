"""Particle state as struct-of-arrays Taichi fields, and the fluid lattice.

Fluid particles occupy slots ``0 .. n_fluid-1``, boundary particles ``n_fluid .. n-1``.
Solvers may reorder particles within each range for memory locality; ``id`` follows
each particle, and ``fluid(name)`` returns arrays in the original (id) order. Slot ``n``
(``ghost``) holds no particle: massless and far from the tank, it is what the CPU's
neighbour lists are padded with (``grid.HashGrid``), so every term it enters is 0.
For a boundary particle ``m`` holds Psi_b = rho0 V_b (Akinci et al. 2012, eq. 5) so the
density sum ``rho_i = sum_j m_j W_ij`` is one formula for both kinds.
No solver data lives here: methods keep their own fields.
"""

import numpy as np
import taichi as ti

from .obstacles import block_axes, keep_fluid


def fluid_layout(scene) -> tuple[np.ndarray, list[int]]:
    """All fluid blocks on one lattice of spacing 2r anchored at the tank origin; a block
    holds the whole lattice cells that fit in it (never a particle closer than r to its
    faces, so fluid next to a wall does not overlap the wall's particles), less the
    points within r of an obstacle (``obstacles.keep_fluid``: the same gap to its
    particles). Returns the positions and, per block, the points obstacles removed."""
    d = 2.0 * scene.particles.radius
    pts, removed = [], []
    for b in scene.blocks:
        x = np.stack(np.meshgrid(*block_axes(b, d), indexing="ij"), axis=-1).reshape(-1, scene.dim)
        keep = keep_fluid(x, scene)
        pts.append(x[keep])
        removed.append(int(len(x) - keep.sum()))
    x = np.concatenate(pts)
    key = np.round(x / d * 2).astype(np.int64)  # overlapping blocks share lattice points
    _, first = np.unique(key, axis=0, return_index=True)
    return x[np.sort(first)], removed


def fluid_positions(scene) -> np.ndarray:
    """The fluid particles of ``fluid_layout``."""
    return fluid_layout(scene)[0]


GHOST_X = -1.0e3  # m, every coordinate of the ghost slot: far outside any tank


@ti.data_oriented
class ParticleState:
    def __init__(self, dim: int, n_fluid: int, n_boundary: int):
        self.dim, self.n_fluid, self.n_boundary = dim, n_fluid, n_boundary
        self.n = n_fluid + n_boundary
        self.ghost = self.n  # the padding slot, see the module docstring
        n = self.n + 1
        self.x = ti.Vector.field(dim, float, n)  # m
        self.v = ti.Vector.field(dim, float, n)  # m/s
        self.a = ti.Vector.field(dim, float, n)  # m/s^2, non-pressure acceleration
        self.rho = ti.field(float, n)  # kg/m^3
        self.p = ti.field(float, n)  # Pa
        self.m = ti.field(float, n)  # kg (fluid) or Psi_b = rho0 V_b (boundary)
        self.n_neighbors = ti.field(ti.i32, n)  # fluid neighbours at the last density pass
        self.id = ti.field(ti.i32, n)  # the particle's index when loaded
        self.persistent = (self.x, self.v, self.rho, self.p, self.m, self.id)  # what a reorder must carry
        self._tmp_vector = ti.Vector.field(dim, float, n)  # scratch for reorder()
        self._tmp_float = ti.field(float, n)
        self._tmp_int = ti.field(ti.i32, n)
        self._gathers = tuple((f, self._scratch_for(f)) for f in self.persistent)

    def _scratch_for(self, f):
        """The scratch field reorder() moves ``f`` through (shared by fields of one kind)."""
        if isinstance(f, ti.MatrixField):
            return self._tmp_vector
        return self._tmp_int if f.dtype == ti.i32 else self._tmp_float

    def load(self, x: np.ndarray, v: np.ndarray, m: np.ndarray) -> None:
        """Positions, velocities and masses of slots 0..n-1; the ghost rests at GHOST_X, mass 0."""
        ghost = np.full((1, self.dim), GHOST_X)
        self.x.from_numpy(np.concatenate([x, ghost]).astype(np.float32))
        self.v.from_numpy(np.concatenate([v, np.zeros_like(ghost)]).astype(np.float32))
        self.m.from_numpy(np.append(m, 0.0).astype(np.float32))
        self.id.from_numpy(np.arange(self.n + 1, dtype=np.int32))

    def fluid(self, name: str) -> np.ndarray:
        """A copy of one field for the fluid particles only, in id order."""
        return self._in_id_order(name, 0, self.n_fluid)

    def boundary(self, name: str) -> np.ndarray:
        """A copy of one field for the boundary particles only, in id order."""
        return self._in_id_order(name, self.n_fluid, self.n)

    def _in_id_order(self, name: str, lo: int, hi: int) -> np.ndarray:
        values = getattr(self, name).to_numpy()[lo:hi]  # slots lo..hi-1 hold ids lo..hi-1
        out = np.empty_like(values)
        out[self.id.to_numpy()[lo:hi] - lo] = values
        return out

    def reorder(self, order, lo: int, count: int) -> None:
        """Move particle lo + order[k] to slot lo + k, for k < count, in every persistent field."""
        self._gather(order, lo, count)

    @ti.kernel
    def _gather(self, order: ti.template(), lo: ti.i32, count: ti.i32):
        """One kernel for every field (each field a kernel compiled 0.15 s apiece, per
        simulation, on the 2-core test VM); the loops run one after the other."""
        for pair in ti.static(self._gathers):
            f, tmp = ti.static(pair[0], pair[1])
            for k in range(count):
                tmp[k] = f[lo + order[k]]
            for k in range(count):
                f[lo + k] = tmp[k]
