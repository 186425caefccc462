"""The SPH time step, written once; pressure solvers override ``solve_pressure``.

``step(dt)``: neighbours (grid and lists rebuilt when due: with a list skin, once a
particle has moved half of it since the last build) -> density -> non-pressure
acceleration (gravity, viscosity) -> ``solve_pressure(dt)`` -> symplectic Euler and walls,
fused with the reduction that feeds the time step and the health check. Each pass body
is a per-particle ``ti.func`` of ``sums.NeighbourSums`` (``density_at``,
``nonpressure_at``, ``pressure_accel_at``), so a solver fuses passes that only read what
the previous one wrote (``forces_pass``).
The same kernels run on every backend. The time step is the MIN of the CFL, force and
viscous bounds (Becker & Teschner 2007, eqs. 12-13; Monaghan 1992) times the scene's
CFL number.
"""

import math
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

from ..grid import HashGrid
from ..grid_layout import list_slots
from ..particles import ParticleState
from ..scan import ordered_sum, sum_block
from ..smoothing import make_kernel
from .sums import NeighbourSums

REORDER_EVERY = 25  # steps between reorders of the fluid by grid slot
# dt <= VISCOUS_NUMBER h^2 / nu for the laminar viscosity (Morris et al. 1997), not scaled
# by the CFL number: the explicit viscous update grows without bound above ~0.2 (2D still
# water, nu = 2 m^2/s: v_max x2 a step at 0.4 h^2 / nu, still at 0.125)
VISCOUS_NUMBER = 0.125


@dataclass(frozen=True)
class Health:
    """Where a run counts as diverged. A step that breaks one of these is not trusted."""

    max_mean_compression: float = 0.10  # mean of max(rho/rho0 - 1, 0) over fluid particles
    max_speed_factor: float = 20.0  # v_max above this times the expected speed sqrt(2 g H) (+ c)
    max_nonconverged_steps: int = 50  # consecutive PCISPH steps that hit max_iterations
    # kernel supports a fluid particle may move in one step: one farther leaves every
    # neighbour it was summed with (a fixed dt far above the CFL bound; the adaptive step
    # keeps it under 0.4 h)
    max_step_move: float = 1.0


@dataclass
class StepStats:
    v_max: float
    a_max: float
    density_error_avg: float  # fraction, mean over fluid of max(rho/rho0 - 1, 0)
    density_error_max: float
    non_finite: int
    outside: int
    dt: float = 0.0  # s, the step taken (PCISPH may redo a step at a fraction of the dt asked)
    retries: int = 0  # times the step was redone (PCISPH: at half its dt, or half delta)


class Diverged(RuntimeError):
    """The health check found a state that cannot be trusted."""


@ti.data_oriented
class Solver(NeighbourSums):
    name = "base"
    uses_sound_speed = False  # whether the CFL bound carries the speed of sound

    def __init__(self, scene, state: ParticleState, boundary):
        self.scene, self.state, self.boundary = scene, state, boundary
        self.dim = scene.dim
        self.rho0 = scene.physics.rest_density
        self.radius = scene.particles.radius
        self.support = scene.particles.support_factor * self.radius
        self.h_s = 0.5 * self.support  # smoothing length (Monaghan's h)
        self.volume0 = (2.0 * self.radius) ** self.dim  # m^dim, V0 = (2r)^dim
        self.c = scene.speed_of_sound
        self.dt_cap = self.step_cap(scene)  # s, the adaptive step's cap
        self.W = make_kernel(scene.physics.kernel, self.support, self.dim)
        self.h2 = self.support * self.support
        # Verlet lists: neighbours within (1 + skin) support are listed; the lists hold
        # while no particle has moved more than half the skin since they were built.
        self.skin = self.neighbor_skin(scene)
        self.moved_limit_sq = (0.5 * self.skin * self.support) ** 2
        self.rebuild_due = True  # whether the next step rebuilds grid and lists
        self.rebuilds = 0  # grid rebuilds so far (every step without skin)
        self.steps_since_reorder = 0
        list_radius = (1.0 + self.skin) * self.support
        slots = list_slots(self.dim, list_radius / (2.0 * self.radius))
        self.grid = HashGrid(
            state.n,
            self.dim,
            list_radius,
            slots,
            domain=scene.tank.size,
            track_motion=self.skin > 0,
            pad_with=state.ghost,
        )
        self.phase_times: dict | None = None  # see _lap
        self._lap_start = 0.0
        self.n_fluid = state.n_fluid
        self.gravity = ti.Vector(list(scene.gravity))
        self.viscosity = scene.physics.viscosity  # may change at run time (kernel argument)
        self.gravity_factor = 1.0  # user factor on gravity (viewer slider), applied each step
        self.boundary_viscosity = scene.physics.boundary_viscosity
        self.has_viscosity = self.viscosity > 0 or self.boundary_viscosity > 0
        self.artificial = scene.physics.viscosity_model == "artificial"
        # density from the continuity equation, integrated in time, instead of the kernel
        # sum (WCSPH's option; see ``continuity_pass``); delta h c0 of its density diffusion
        self.continuity = False
        self.delta_h_c = 0.0
        self.dt_rho = 0.0  # s, the last step's dt: the continuity update's (see continuity_pass)
        self.tank = tuple(scene.tank.size)
        self.a_p = ti.Vector.field(self.dim, float, max(state.n, 1))  # pressure acceleration
        # Bonet & Lok's gradient correction of the pressure acceleration (``sums.correction_of``)
        self.corrected = scene.physics.gradient_correction
        if self.corrected:
            self.grad_l = ti.Matrix.field(self.dim, self.dim, float, max(state.n_fluid, 1))
        # the gravity factor of the last step (set by ``step``); before the first, t = 0's,
        # which the probes' first row reads
        self.gravity_scale = self.gravity_ramp(0.0)
        self._stats_out = np.zeros(8)  # written by the integrating kernel: see integrate_pass
        self.sum_block = sum_block(self.n_fluid)  # terms per block of the fixed-order sums
        self.partial_sums = ti.field(float, max(1, -(-self.n_fluid // self.sum_block)))
        self.define_sums()
        boundary.bind(self)

    def step_cap(self, scene) -> float:
        """s, the cap of the adaptive step: ``time.dt_max``."""
        return scene.time.dt_max

    def neighbor_skin(self, scene) -> float:
        """Skin of the neighbour lists as a fraction of the support (0: rebuilt every step)."""
        return 0.0

    def prepare(self) -> None:
        """Once before the first step: boundary volumes on the initial grid."""
        s = self.state
        self.grid.build(s.x, s.n, self.n_fluid)
        self._reorder(self.n_fluid, s.n)  # walls never move: put them in space order once
        self._reorder(0, self.n_fluid)
        self.grid.build(s.x, s.n, self.n_fluid)
        self.boundary.prepare(self)
        self.compute_density()  # rho, neighbour counts at t = 0

    # --- the step -------------------------------------------------------------
    def step(self, dt: float, t: float = 0.0) -> StepStats:
        """Advance from time t by dt, or by the fraction of it ``solve_pressure`` took;
        the returned stats hold the dt taken."""
        self._lap("between steps")
        g_scale = self.gravity_scale = self.gravity_factor * self.gravity_ramp(t)
        self.steps_since_reorder += 1
        rebuild = self.rebuild_due
        if rebuild:
            self.sort_neighbors()
        self._forces(self.viscosity, self.boundary_viscosity, g_scale, dt, self.dt_rho, rebuild)
        self._lap("neighbours, density, forces")
        dt, retries = self.solve_pressure(dt)
        self._lap("pressure solve")
        self._integrate(dt, self._stats_out)
        self.dt_rho = dt
        self._lap("integrate")
        return self.step_stats(dt, retries)

    def sort_neighbors(self) -> None:
        """The grid's sort at the current positions (the lists follow in ``_forces``);
        REORDER_EVERY steps after the last reorder, the fluid is first put in the last
        sort's order, so that neighbours stay close in memory."""
        self.rebuilds += 1
        if self.steps_since_reorder >= REORDER_EVERY:  # by the last build's sort: close enough
            self._reorder(0, self.n_fluid)
        s = self.state
        self.grid.sort(s.x, s.n, self.n_fluid)

    def step_stats(self, dt: float, retries: int) -> "StepStats":
        """The integration's reduction (``integrate_pass``) as StepStats; decides whether
        the next step rebuilds the lists."""
        v_max, a_max, err_sum, err_max, bad, outside, moved_sq = self._stats_out[:7].tolist()
        self.rebuild_due = self.skin == 0 or not moved_sq <= self.moved_limit_sq
        err_avg = err_sum / max(self.n_fluid, 1)
        return StepStats(v_max, a_max, err_avg, err_max, int(bad), int(outside), dt=dt, retries=retries)

    @ti.kernel
    def _forces(self, nu: float, nu_b: float, g_scale: float, dt: float, dt_rho: float, rebuild: ti.template()):
        """Neighbour lists (after ``sort_neighbors``) and density, or the density alone
        over the kept lists, then the solver's ``forces_pass``."""
        if ti.static(rebuild):
            s = self.state
            self.grid.lists_pass(s.x, s.n, self.n_fluid, self._density_one)
        else:
            self.density_pass()
        if ti.static(self.continuity):
            self.continuity_pass(dt_rho, g_scale)
        self.forces_pass(nu, nu_b, g_scale, dt)

    @ti.func
    def forces_pass(self, nu, nu_b, g_scale, dt):
        """Non-pressure acceleration, and what of the pressure work reads only the density
        (WCSPH: all of it; PCISPH: the first prediction)."""
        raise NotImplementedError

    def solve_pressure(self, dt: float) -> tuple:
        """The pressure work left after ``forces_pass``; returns (dt taken, redos)."""
        raise NotImplementedError

    def _lap(self, phase: str) -> None:
        """With ``phase_times`` set to a dict, wait for the device and charge the time
        since the last lap to ``phase`` (for the perf bench; off by default)."""
        if self.phase_times is not None:
            ti.sync()
            now = time.perf_counter()
            self.phase_times[phase] = self.phase_times.get(phase, 0.0) + now - self._lap_start
            self._lap_start = now

    def _reorder(self, lo: int, hi: int) -> None:
        """Put particles lo..hi-1 in the grid's slot order, i.e. in space order, so that
        neighbours sit close in memory."""
        self.grid.compute_order(lo, hi)
        self.state.reorder(self.grid.order, lo, hi - lo)
        self.steps_since_reorder = 0

    def gravity_ramp(self, t: float) -> float:
        """0.5 (sin((t / t_ramp - 0.5) pi) + 1) for t < t_ramp, else 1 (Adami et al. 2012,
        sec. 4.1): gravity switched on smoothly excites no pressure waves."""
        t_ramp = self.scene.physics.gravity_ramp
        if t >= t_ramp:
            return 1.0
        return 0.5 * (math.sin((t / t_ramp - 0.5) * math.pi) + 1.0)

    def time_step(self, v_max: float, a_max: float) -> float:
        """dt = min(cfl * min(h/(c + v_max), sqrt(h/a_max)), 0.125 h^2/nu), capped at
        dt_max (``step_cap``); nu the larger of the fluid's and the walls' viscosity."""
        t = self.scene.time
        if t.dt > 0:
            return t.dt
        return t.cfl * min(self.step_bounds(v_max, a_max).values())

    def step_bounds(self, v_max: float, a_max: float) -> dict:
        """``time_step``'s bounds divided by the CFL number, in s, keyed by what sets each."""
        cfl = self.scene.time.cfl
        c = self.c if self.uses_sound_speed else 0.0
        cap = "time.dt_max" if self.dt_cap >= self.scene.time.dt_max else "pcisph.acoustic_cfl h / c0"
        bounds = {f"the cap, {cap}": self.dt_cap / cfl}
        if c + v_max > 0:
            bounds["the speed of sound, h / (c + v_max)"] = self.h_s / (c + v_max)
        if a_max > 0:
            bounds["the acceleration, sqrt(h / a_max)"] = math.sqrt(self.h_s / a_max)
        nu = max(self.viscosity, self.boundary_viscosity)
        if nu > 0 and not self.artificial:
            bounds["the viscosity, 0.125 h^2 / nu"] = VISCOUS_NUMBER * self.h_s**2 / nu / cfl
        return bounds

    # --- passes shared by every solver ----------------------------------------
    @ti.kernel
    def compute_density(self):
        self.density_pass()
        if ti.static(self.continuity):
            self.continuity_pass(0.0, 1.0)  # the equation of state of the density held

    @ti.func
    def density_pass(self):
        """rho of every fluid particle over the kept lists."""
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            self._density_one(i)

    @ti.func
    def _density_one(self, i):
        """rho_i and the fluid-neighbour count at the current positions, then the solver's
        per-particle ``_after_density``."""
        s = self.state
        if ti.static(self.continuity):  # the same walk gives the count and d rho / dt
            acc = self.continuity_sums(neighbors=0.0, rate=0.0, rate_hydro=0.0)
            self.grid.for_each_neighbor(i, s.x, self._visit_continuity, acc)
            s.n_neighbors[i] = ti.cast(acc.neighbors, ti.i32)
            self.drho[i] = ti.Vector([acc.rate, acc.rate_hydro])
        else:
            rho_i, n_nb = self.density_at(i, s.x)
            s.n_neighbors[i] = n_nb
            s.rho[i] = rho_i
            self._after_density(i)

    @ti.func
    def continuity_pass(self, dt_rho, g_scale):
        """rho += dt_rho d rho / dt, the rate the density pass took at the current x and v
        (its diffusion's hydrostatic part scaled by the gravity of the step), then the
        solver's ``_after_density``. Run at the start of a step, it is the density half of
        the symplectic Euler step that moved the particles: v and x of the last step first,
        then rho with that v (forward Euler in both grows the acoustic modes without bound)."""
        s = self.state
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            rate = self.drho[i]
            s.rho[i] += dt_rho * (rate[0] - g_scale * rate[1])
            self._after_density(i)

    @ti.func
    def _after_density(self, i):
        """Per-particle work fused into the density pass (WCSPH: its equation of state)."""

    @ti.func
    def _after_integrate(self, i):
        """Per-particle work fused into the integration (PCISPH: the pressure that acted)."""

    @ti.func
    def nonpressure_pass(self, nu, nu_b, g_scale):
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            self.state.a[i] = self.nonpressure_at(i, nu, nu_b, g_scale)

    @ti.func
    def acceleration_pass(self, x: ti.template()):
        """a_p from state.p at positions x, walls included: a boundary neighbour b acts
        like fluid of mass Psi_b, density rho0 and its extrapolated pressure p_b
        (Akinci et al. 2012, eq. 10 with p_b from Adami et al. 2012)."""
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            self.a_p[i] = self.pressure_accel_at(i, x)

    @ti.kernel
    def _integrate(self, dt: float, out: ti.types.ndarray()):
        self.integrate_pass(dt, out)

    @ti.func
    def integrate_pass(self, dt, out: ti.template()):
        """Symplectic Euler, v += dt a then x += dt v (K19 sec. 3.3), fused with the
        reduction that feeds the time step and the health check, written to ``out``:
        v_max, a_max, sum and max of the compression, non-finite and outside counts, the
        largest squared move since the lists were built. The compression's sum is taken
        in a fixed order (``scan.ordered_sum``): the same run gives the same numbers."""
        stats = self._integrate_fluid(dt)
        stats[0], stats[1] = ti.sqrt(stats[0]), ti.sqrt(stats[1])
        stats[2] = ordered_sum(self._compression, self.n_fluid, self.sum_block, self.partial_sums)
        for k in ti.static(range(7)):
            out[k] = stats[k]

    @ti.func
    def _compression(self, i):
        """max(rho_i / rho0 - 1, 0): the density error of fluid particle i."""
        return ti.max(self.state.rho[i] / self.rho0 - 1.0, 0.0)

    @ti.func
    def _integrate_fluid(self, dt):
        """``integrate_pass``'s loop; returns the reduction with v_max and a_max squared
        (and no compression sum)."""
        s = self.state
        v_max, a_max, err_max, bad, outside, moved = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        margin = self.support
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            a = s.a[i] + self.a_p[i]
            v = s.v[i] + dt * a
            x, v = self.boundary.collide(s.x[i] + dt * v, v)
            s.x[i], s.v[i] = x, v
            if ti.static(self.skin > 0):
                ti.atomic_max(moved, self.grid.moved_sq(i, s.x))
            self._after_integrate(i)
            v2, a2 = v.norm_sqr(), a.norm_sqr()
            if not (ti.math.isinf(v2) or ti.math.isnan(v2) or ti.math.isnan(a2) or ti.math.isinf(a2)):
                ti.atomic_max(v_max, v2)
                ti.atomic_max(a_max, a2)
            else:
                bad += 1.0
            ti.atomic_max(err_max, self._compression(i))
            for d in ti.static(range(self.dim)):
                if not (-margin <= x[d] <= self.tank[d] + margin):
                    outside += 1.0
        return ti.Vector([v_max, a_max, 0.0, err_max, bad, outside, moved])
