"""Tank walls and obstacles: boundary particles (Akinci et al. 2012) or the report's
plane walls.

Both kinds share one interface: ``positions()`` gives the boundary particles to add
to the state (none for planes), ``prepare(solver)`` runs once before the first step,
``extrapolate_pass`` (a ti.func) sets the wall pressure before each pressure-acceleration pass,
and ``collide(x, v)`` is a ``ti.func`` applied after each position update. With boundary
particles it only keeps fluid out of the obstacles' boxes (``BoxExit``): a scene without
obstacles compiles nothing there and pays nothing for it.
"""

import numpy as np
import taichi as ti

from . import obstacles


def _axis_points(length: float, spacing: float, layers: int) -> tuple[np.ndarray, float]:
    n = max(1, round(length / spacing))
    s = length / n  # fit the wall lattice to the tank exactly
    k = np.arange(-layers, n + layers)
    return (k + 0.5) * s, s


@ti.data_oriented
class BoxExit:
    """Keeps points out of boxes: a point inside box k (each coordinate strictly between
    lo and hi) goes to the nearest of the box's faces that meet fluid (not one on a tank
    wall), and its velocity into the box along that face's normal n is reversed keeping
    the fraction ``restitution``: v_n -> -e v_n (e = 0 removes it). Boxes and faces are
    compile-time constants; none compiles to nothing."""

    def __init__(self, scene, grow: float, restitution: float):
        self.dim, self.restitution = scene.dim, restitution
        self.lo = tuple(tuple(a - grow for a in o.min) for o in scene.obstacles)  # m, per box
        self.hi = tuple(tuple(b + grow for b in o.max) for o in scene.obstacles)
        self.faces = []  # per box, its exposed faces: (axis, side: -1 lower / +1 upper, coordinate)
        for k, o in enumerate(scene.obstacles):
            exposed = obstacles.exposed_faces(o, scene.tank.size)
            faces = [(d, -1, self.lo[k][d]) for d in range(self.dim) if exposed[d][0]]
            self.faces.append(tuple(faces + [(d, 1, self.hi[k][d]) for d in range(self.dim) if exposed[d][1]]))
        self.faces = tuple(self.faces)

    @ti.func
    def collide(self, x, v):
        for k in ti.static(range(len(self.faces))):
            inside = True
            for d in ti.static(range(self.dim)):
                inside = inside and self.lo[k][d] < x[d] and x[d] < self.hi[k][d]
            if inside:
                depth = 1e30  # m, to the nearest exposed face: side (face - x_d) > 0 inside
                for f in ti.static(self.faces[k]):
                    depth = ti.min(depth, f[1] * (f[2] - x[f[0]]))
                done = False
                for f in ti.static(self.faces[k]):
                    if not done and f[1] * (f[2] - x[f[0]]) == depth:
                        x[f[0]] = f[2]
                        if f[1] * v[f[0]] < 0:  # moving inwards through this face
                            v[f[0]] *= -self.restitution
                        done = True
        return x, v


@ti.func
def clamp_into(x, v, lo: ti.template(), hi: ti.template(), restitution: ti.template()):
    """x put back into the box [lo, hi] (tuples: compile-time constants); the velocity
    through a face it crossed reversed keeping the fraction ``restitution``."""
    for d in ti.static(range(x.n)):
        if x[d] < lo[d]:
            x[d] = lo[d]
            if v[d] < 0:
                v[d] *= -restitution
        elif x[d] > hi[d]:
            x[d] = hi[d]
            if v[d] > 0:
                v[d] *= -restitution
    return x, v


@ti.data_oriented
class ParticleWalls:
    """A closed box of boundary particles on the fluid's lattice, ``layers`` deep behind
    each inner face, acting on fluid with Psi_b = rho0 V_b (Akinci et al. 2012, eq. 5).

    V_b: ``lattice`` gives every wall particle the volume of its lattice cell (the fluid's
    where the tank is a multiple of the spacing 2r), which makes
    the density of a fluid particle at rest next to a flat wall or in a corner exactly
    that of the interior. ``akinci`` uses V_b = 1 / sum_k W_bk over boundary neighbours
    (eq. 4), meant for walls sampled as a thin sheet: on this lattice it over-weights
    the wall (+7.5 % density next to a wall in 2D at support 4r, measured).

    Wall pressure p_b is extrapolated from the fluid around b with the hydrostatic
    correction (Adami, Hu & Adams 2012, eq. 27), so the fluid row on a wall carries the
    pressure of the fluid above it.

    Obstacles (``obstacles.shell``) add their particles after the tank's, each on its own
    fitted lattice with its own cell volume, and are treated like the walls from there
    on: the same volumes, pressure extrapolation and neighbour lists. ``collide`` keeps
    fluid out of their boxes, a backstop for a particle pushed through the layers.
    """

    def __init__(self, scene):
        self.scene = scene
        d = 2.0 * scene.particles.radius
        axes, spacings = zip(*(_axis_points(length, d, scene.tank.layers) for length in scene.tank.size))
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, scene.dim)
        inside = np.all((grid > 0) & (grid < np.asarray(scene.tank.size)), axis=1)
        parts = [(grid[~inside], float(np.prod(spacings)) / d**scene.dim)]  # (points, lattice cell / fluid's)
        parts += [obstacles.shell(o, scene) for o in scene.obstacles]
        self._x = np.concatenate([x for x, _ in parts])
        self.volume_ratio = np.concatenate([np.full(len(x), ratio) for x, ratio in parts])  # per particle
        self.exit = BoxExit(scene, grow=0.0, restitution=0.0)
        self.lo = (0.0,) * scene.dim  # m, the inner faces (compile-time constants)
        self.hi = tuple(float(s) for s in scene.tank.size)
        # extrapolate_pass's sums over fluid f: p_f W_bf, W_bf, g . rho_f (x_b - x_f) W_bf
        self.wall_sums = ti.types.struct(pw=float, w=float, hydro_w=float)

    def positions(self) -> np.ndarray:
        return self._x

    def bind(self, solver) -> None:
        self.solver = solver

    def prepare(self, solver) -> None:
        if self.scene.tank.volume == "akinci":
            self._akinci_volumes()
        else:
            self._lattice_volumes(solver.state)

    def _lattice_volumes(self, s) -> None:
        """Psi_b = rho0 V_b = m_fluid V_b / V0 (m_fluid = rho0 V0, ``particle_mass``), by
        each wall particle's id: ``prepare`` has put the walls in space order."""
        m = s.m.to_numpy()
        ids = s.id.to_numpy()[s.n_fluid : s.n] - s.n_fluid
        m[s.n_fluid : s.n] = float(m[0]) * self.volume_ratio[ids]
        s.m.from_numpy(m)

    @ti.kernel
    def _akinci_volumes(self):
        s = self.solver.state
        for b in range(self.solver.n_fluid, s.n):
            acc = ti.Vector([self.solver.W.value(0.0)])
            self.solver.grid.scan_cells(b, s.x, self._visit_volume, acc)  # walls' lists hold fluid only
            s.m[b] = self.solver.rho0 / acc[0]

    @ti.func
    def _visit_volume(self, i, j, r_ij, acc: ti.template()):
        if j >= self.solver.n_fluid:
            acc[0] += self.solver.W.value(r_ij.norm())

    @ti.func
    def extrapolate_pass(self, g_scale):
        """p_b = (sum_f p_f W_bf + g . sum_f rho_f (x_b - x_f) W_bf) / sum_f W_bf, >= 0,
        for the walls with fluid in their lists (no other wall's p is read)."""
        s, grid = self.solver.state, self.solver.grid
        ti.loop_config(serialize=grid.serial_passes)
        for q in range(grid.n_near_static[None]):
            b = grid.near_static[q]
            acc = self.wall_sums(pw=0.0, w=0.0, hydro_w=0.0)
            self.solver.grid.for_each_neighbor(b, s.x, self._visit_pressure, acc, {"g_scale": g_scale})
            p = 0.0
            if acc.w > 0:
                p = ti.max((acc.pw + acc.hydro_w) / acc.w, 0.0)
            s.p[b] = p

    @ti.func
    def _visit_pressure(self, i, j, r_ij, acc: ti.template(), g_scale):
        if j < self.solver.n_fluid:
            s = self.solver.state
            w = self.solver.W.value(r_ij.norm())
            acc.pw += s.p[j] * w
            acc.w += w
            acc.hydro_w += g_scale * s.rho[j] * self.solver.gravity.dot(r_ij) * w

    @ti.func
    def collide(self, x, v):
        """A last resort, not the wall: a fluid particle that has crossed an inner face
        (a jet driven through the wall layers at an impact) is put back on the face, its
        outward velocity removed. Particles the wall holds, at r and more, are untouched."""
        x, v = clamp_into(x, v, self.lo, self.hi, 0.0)
        return self.exit.collide(x, v)


@ti.data_oriented
class PlaneWalls:
    """The report's walls: a particle closer than r to a face is put back at r and its
    normal velocity reversed, keeping the fraction ``restitution``. An obstacle is a box
    of such faces: fluid is kept r away from it the same way (``BoxExit``)."""

    def __init__(self, scene):
        self.dim = scene.dim
        r = scene.particles.radius
        self.lo = (r,) * scene.dim  # m, tuples: compile-time constants
        self.hi = tuple(s - r for s in scene.tank.size)
        self.restitution = scene.tank.restitution
        self.exit = BoxExit(scene, grow=r, restitution=scene.tank.restitution)

    def positions(self) -> np.ndarray:
        return np.zeros((0, self.dim))

    def bind(self, solver) -> None:
        pass

    @ti.func
    def extrapolate_pass(self, g_scale):
        pass

    def prepare(self, solver) -> None:
        pass

    @ti.func
    def collide(self, x, v):
        x, v = clamp_into(x, v, self.lo, self.hi, self.restitution)
        return self.exit.collide(x, v)


BOUNDARIES = {"particles": ParticleWalls, "planes": PlaneWalls}


def make_boundary(scene):
    return BOUNDARIES[scene.tank.boundary](scene)


__all__ = ["BOUNDARIES", "make_boundary"]
