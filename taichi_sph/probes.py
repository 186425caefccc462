"""Probes: pressure and free-surface height at fixed points, and ``probes.csv``.

A **pressure** probe at x reads the Shepard-normalised kernel average (Shepard 1968) of
the fluid pressure carried to x with its hydrostatic part, over the fluid particles j
within the support of x, as the wall particles' pressure is (Adami, Hu & Adams 2012,
eq. 27):

    p(x) = max(0, sum_j (p_j + rho_j g . (x - x_j)) W(|x - x_j|) / sum_j W(|x - x_j|)),
    0 when no particle is that near.

Dividing by the kernel sum makes the reading an average, so a probe on a wall face,
where the wall cuts the kernel and only the fluid on one side contributes, reads the
pressure of the first rows of fluid rather than a truncated sum; the hydrostatic term
carries each row's pressure to the face. Without it (``output.probe_pressure =
"shepard"``: the plain average of p_j), the rows at r and 3r from the face (support 4r)
average to a mean distance of about r, and on the floor under still water of depth H
the exact field reads about rho0 g (H - r) (-2.1 % on settled particles at r = 10 mm,
H = 0.5 m); carried, the exact field reads rho0 g H, and the probe reads the fluid's own
error. In a linear field away from walls the term averages to zero.

A **height** probe reads the free-surface height above the floor (y = 0) at the probe's
horizontal position (x in 2D, x and z in 3D; its vertical coordinate is not used): the
height of the highest fluid particle whose horizontal distance from the probe is at most
one lattice spacing 2r, plus the particle radius r, 0 when that column is empty. Fluid
particles sit at the centres of lattice cells of edge 2r, so still water of depth H
starts reading exactly H (the top row at H - r). A particle counts only with at least
FRONT_MIN_NEIGHBORS fluid neighbours (as for the front), so a lone droplet flying over
the column is not the surface.

All probes are evaluated by one kernel call per sample. The sums run in an order fixed
by the particle slots, not by thread scheduling (the scheme of ``scan.ordered_sum``, for
every probe at once): blocks of particles, one thread per block and probe, then the
blocks' partial sums in block order, one thread per probe. The height is a maximum,
exact in any order. So the same run writes the same probes.csv, bit for bit.
"""

import math
import os
import sys
from pathlib import Path

import numpy as np
import taichi as ti

from .io import OutputError, atomic_write
from .scan import sum_block
from .scene_model import UP_AXIS
from .simulation import FRONT_MIN_NEIGHBORS

KIND_CODES = {"pressure": 0, "height": 1}
EMPTY = -1.0e30  # m, the top of a column without fluid: below any floor


def probe_slot(t: float, probe_dt: float) -> int:
    """The multiple of probe_dt that time t has reached: a row is due when it grows."""
    return math.floor((t + 1e-12) / probe_dt)


@ti.data_oriented
class ProbeSet:
    """The scene's probes on a simulation's fluid; ``sample()`` returns one value per
    probe (Pa or m) at the current state. A sample visits every fluid particle once per
    probe, without the grid: probes are few, and samples rarer than steps. ``pressure``
    names the pressure reading ("carried" or "shepard"); by default the scene's
    ``output.probe_pressure``."""

    def __init__(self, probes, solver, state, pressure: str | None = None):
        self.count = len(probes)
        self.dim = state.dim
        self.state, self.W = state, solver.W
        self.solver, self.gravity = solver, solver.gravity
        self.carried = (pressure or solver.scene.output.probe_pressure) == "carried"
        self.n_fluid = solver.n_fluid
        self.support = solver.support
        self.radius = solver.radius
        self.half_width = 2.0 * solver.radius  # m, the height column's: one lattice spacing
        self.block = sum_block(self.n_fluid)
        self.n_blocks = max(1, -(-self.n_fluid // self.block))
        self.position = ti.Vector.field(self.dim, float, self.count)
        self.kind = ti.field(ti.i32, self.count)
        self.partial = ti.Vector.field(3, float, (self.n_blocks, self.count))  # sum p W, sum W, top
        self.value = ti.field(float, self.count)
        self.position.from_numpy(np.array([p.position for p in probes], dtype=self.position.to_numpy().dtype))
        self.kind.from_numpy(np.array([KIND_CODES[p.kind] for p in probes], dtype=np.int32))

    def sample(self) -> np.ndarray:
        self._sample(self.solver.gravity_scale)
        return self.value.to_numpy()

    @ti.kernel
    def _sample(self, g_scale: float):
        for b, q in ti.ndrange(self.n_blocks, self.count):
            acc = ti.Vector([0.0, 0.0, EMPTY])
            for j in range(b * self.block, ti.min((b + 1) * self.block, self.n_fluid)):
                if self.kind[q] == 0:
                    acc += self._pressure_term(q, j, g_scale)
                else:
                    acc[2] = ti.max(acc[2], self._top_term(q, j))
            self.partial[b, q] = acc
        for q in range(self.count):
            acc = ti.Vector([0.0, 0.0, EMPTY])
            for b in range(self.n_blocks):
                part = self.partial[b, q]
                acc[0] += part[0]
                acc[1] += part[1]
                acc[2] = ti.max(acc[2], part[2])
            pressure = ti.select(acc[1] > 0.0, acc[0] / ti.max(acc[1], 1e-30), 0.0)
            if ti.static(self.carried):  # (as the walls' pressure: a point above the surface reads 0)
                pressure = ti.max(pressure, 0.0)
            height = ti.select(acc[2] > EMPTY, acc[2] + self.radius, 0.0)
            self.value[q] = ti.select(self.kind[q] == 0, pressure, height)

    @ti.func
    def _pressure_term(self, q, j, g_scale):
        """((p_j + rho_j g . (x_q - x_j)) W, W, -) of fluid particle j for pressure probe q,
        g the step's gravity (ramped: g_scale); (p_j W, W, -) for the plain average."""
        r_qj = self.position[q] - self.state.x[j]
        r = r_qj.norm()
        w = ti.select(r < self.support, self.W.value(r), 0.0)
        p = self.state.p[j]
        if ti.static(self.carried):
            p += g_scale * self.state.rho[j] * self.gravity.dot(r_qj)
        return ti.Vector([p * w, w, 0.0])

    @ti.func
    def _top_term(self, q, j):
        """The height of fluid particle j if it is in height probe q's column and not alone."""
        d = self.state.x[j] - self.position[q]
        d[UP_AXIS] = 0.0
        inside = (d.norm() <= self.half_width) & (self.state.n_neighbors[j] >= FRONT_MIN_NEIGHBORS)
        return ti.select(inside, self.state.x[j][UP_AXIS], EMPTY)


class ProbeLog:
    """A run's ``probes.csv`` (at ``path``): header ``t,<name>,...`` (t in s, each probe in SI
    units), then a row at t = 0 and one at the first step that reaches each further
    multiple of ``probe_dt`` (one row when a step passes several). Whether a step writes
    depends only on its clock: a row is due when floor(t / probe_dt) has grown since the
    last one. So a run resumed at a checkpoint of time t_c keeps the rows up to t_c and
    goes on exactly as the uninterrupted run did: no gap, no duplicate row."""

    def __init__(self, path: Path, sim, probe_dt: float, resumed: bool):
        probes = sim.scene.probes
        self.path = Path(path)
        self.probe_dt = probe_dt
        self.header = ",".join(["t", *(p.name for p in probes)])
        self.columns = len(probes) + 1
        self.probes = ProbeSet(probes, sim.solver, sim.state)
        kept = self._rows_up_to(sim.t) if resumed else []
        atomic_write(self.path, lambda f: f.write("".join(line + "\n" for line in [self.header, *kept]).encode()))
        self.file = self._guard(lambda: open(self.path, "a", encoding="utf-8"))  # noqa: SIM115 - open for the run
        self.last = self._slot(sim.t) if resumed else -1

    def _slot(self, t: float) -> int:
        return probe_slot(t, self.probe_dt)

    def __call__(self, sim) -> None:
        """Write a row if one is due at ``sim.t``."""
        slot = self._slot(sim.t)
        if slot <= self.last:
            return
        values = self.probes.sample()
        row = ",".join([repr(float(sim.t)), *(str(v) for v in values)]) + "\n"
        self._guard(lambda: self.file.write(row))
        self.last = slot

    def sync(self) -> None:
        """Every row written so far on disk (before a checkpoint that counts on them)."""
        self._guard(lambda: (self.file.flush(), os.fsync(self.file.fileno())))

    def close(self) -> None:
        try:
            self.file.close()
        except OSError:
            pass  # the caller's last sync reported what could not be written

    def _rows_up_to(self, t: float) -> list[str]:
        """The rows of the existing file with time <= t, up to the first that is not a
        whole row (a write cut short); none if the file is missing or of other probes."""
        try:
            lines = self.path.read_text(encoding="utf-8").split("\n")
        except (OSError, UnicodeDecodeError):
            lines = []
        kept = []
        if lines and lines[0] == self.header:
            for line in lines[1:-1]:  # the last piece follows the last newline: empty or cut short
                try:
                    numbers = [float(c) for c in line.split(",")]
                except ValueError:
                    break
                if len(numbers) != self.columns or numbers[0] > t:
                    break
                kept.append(line)
        if t > 0 and not kept:
            print(f"taichi_sph: warning: {self.path} had no rows up to t = {t:.4g} s; it starts again", file=sys.stderr)
        return kept

    def _guard(self, action):
        try:
            return action()
        except OSError as exc:
            if isinstance(exc, OutputError):
                raise
            raise OutputError(exc.errno, exc.strerror or str(exc), str(self.path)) from exc
