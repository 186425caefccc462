"""Tank walls: boundary particles (Akinci et al. 2012) or the report's plane walls.

Both kinds share one interface: ``positions()`` gives the boundary particles to add
to the state (none for planes), ``prepare(solver)`` runs once before the first step,
and ``collide(x, v)`` is a ``ti.func`` applied after each position update (a no-op for
boundary particles, so a scene with particle walls pays nothing for it).
"""

import numpy as np
import taichi as ti

from .particles import block_lattice


def _axis_points(length: float, spacing: float, layers: int) -> tuple[np.ndarray, float]:
    n = max(1, int(round(length / spacing)))
    s = length / n  # fit the wall lattice to the tank exactly
    k = np.arange(-layers, n + layers)
    return (k + 0.5) * s, s


@ti.data_oriented
class ParticleWalls:
    """A closed box of boundary particles on the fluid's lattice, ``layers`` deep behind
    each inner face, acting on fluid with Psi_b = rho0 V_b (Akinci et al. 2012, eq. 5).

    V_b: ``lattice`` gives every wall particle the fluid's lattice volume, which makes
    the density of a fluid particle at rest next to a flat wall or in a corner exactly
    that of the interior. ``akinci`` uses V_b = 1 / sum_k W_bk over boundary neighbours
    (eq. 4), meant for walls sampled as a thin sheet: on this lattice it over-weights
    the wall (+7.5 % density next to a wall in 2D at support 4r, measured).
    """

    def __init__(self, scene):
        self.scene = scene
        d = 2.0 * scene.particles.radius
        axes = [_axis_points(length, d, scene.tank.layers)[0] for length in scene.tank.size]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, scene.dim)
        inside = np.all((grid > 0) & (grid < np.asarray(scene.tank.size)), axis=1)
        self._x = grid[~inside]

    def positions(self) -> np.ndarray:
        return self._x

    def prepare(self, solver) -> None:
        s = solver.state
        if self.scene.tank.volume == "akinci":
            self._volumes(s.x, s.m, s.n_fluid, s.n, solver.rho0)
        else:
            self._lattice_volumes(s.m, s.n_fluid, s.n, s.m[0])  # Psi_b = the fluid mass

    @ti.kernel
    def _lattice_volumes(self, m: ti.template(), n_fluid: ti.i32, n: ti.i32, psi: float):
        for b in range(n_fluid, n):
            m[b] = psi

    @ti.kernel
    def _volumes(self, x: ti.template(), m: ti.template(), n_fluid: ti.i32, n: ti.i32, rho0: float):
        for b in range(n_fluid, n):
            acc = ti.Vector([self.solver_W.value(0.0)])
            self.solver_grid.for_each_neighbor(b, x, self._visit_volume, acc)
            m[b] = rho0 / acc[0]

    @ti.func
    def _visit_volume(self, i, j, r_ij, acc: ti.template()):
        if j >= self.n_fluid:
            acc[0] += self.solver_W.value(r_ij.norm())

    def bind(self, grid, W, n_fluid: int) -> None:
        self.solver_grid, self.solver_W, self.n_fluid = grid, W, n_fluid

    @ti.func
    def collide(self, x, v):
        return x, v


@ti.data_oriented
class PlaneWalls:
    """The report's walls: a particle closer than r to a face is put back at r and its
    normal velocity reversed, keeping the fraction ``restitution``."""

    def __init__(self, scene):
        self.dim = scene.dim
        r = scene.particles.radius
        self.lo = (r,) * scene.dim  # m, tuples: compile-time constants
        self.hi = tuple(s - r for s in scene.tank.size)
        self.restitution = scene.tank.restitution

    def positions(self) -> np.ndarray:
        return np.zeros((0, self.dim))

    def bind(self, grid, W, n_fluid: int) -> None:
        pass

    def prepare(self, solver) -> None:
        pass

    @ti.func
    def collide(self, x, v):
        for d in ti.static(range(self.dim)):
            if x[d] < self.lo[d]:
                x[d] = self.lo[d]
                if v[d] < 0:
                    v[d] *= -self.restitution
            elif x[d] > self.hi[d]:
                x[d] = self.hi[d]
                if v[d] > 0:
                    v[d] *= -self.restitution
        return x, v


BOUNDARIES = {"particles": ParticleWalls, "planes": PlaneWalls}


def make_boundary(scene):
    return BOUNDARIES[scene.tank.boundary](scene)


__all__ = ["BOUNDARIES", "make_boundary", "block_lattice"]
