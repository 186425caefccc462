"""WCSPH: Becker & Teschner 2007, "Weakly compressible SPH for free surface flows".

Pressure from an equation of state, then one pressure-acceleration pass. The Tait
equation (eq. 7) p = B ((rho/rho0)^gamma - 1), B = rho0 c^2 / gamma, with c chosen so
density varies about 1 % (sec. 3); the report's linear EOS p = k (rho - rho0) is the
option ``eos = "linear"``.

Density: the kernel sum of the paper (``density = "summation"``), or the continuity
equation integrated in time with delta-SPH density diffusion (``"continuity"``; see
``Solver.continuity_pass``), which lowers the noise of the pressure on walls (measured in
docs/methods.md). With the continuity equation the fluid starts at the hydrostatic
density of its column (``hydrostatic_density``), so still water starts at rest.
"""

import numpy as np
import taichi as ti

from ..scene_model import UP_AXIS
from .base import Solver


@ti.func
def tait_pressure(rho, rho0, B, gamma):
    return B * ((rho / rho0) ** gamma - 1.0)


@ti.func
def linear_pressure(rho, rho0, k, gamma):
    return k * (rho - rho0)


EQUATIONS_OF_STATE = {"tait": tait_pressure, "linear": linear_pressure}


@ti.data_oriented
class WCSPH(Solver):
    name = "wcsph"
    uses_sound_speed = True

    def __init__(self, scene, state, boundary):
        super().__init__(scene, state, boundary)
        w = scene.wcsph
        self.gamma = w.gamma
        self.eos = EQUATIONS_OF_STATE[w.eos]
        if w.eos == "tait":
            self.eos_stiffness = self.rho0 * self.c**2 / self.gamma  # B, Pa
        else:
            self.eos_stiffness = w.stiffness if w.stiffness > 0 else self.c**2  # k, m^2/s^2
        self.clamp = w.clamp_pressure
        # dp/drho at rho0, m^2/s^2: c^2 for Tait (gamma B / rho0), k for the linear EOS
        self.eos_slope = self.c**2 if w.eos == "tait" else self.eos_stiffness
        self.continuity = w.density == "continuity"
        if self.continuity:
            self.delta_h_c = w.density_diffusion * self.h_s * self.c  # delta h c0, m^2/s
            # kg/m^3/s: d rho / dt at full gravity less the diffusion's hydrostatic part, that part
            self.drho = ti.Vector.field(2, float, max(state.n_fluid, 1))

    def neighbor_skin(self, scene) -> float:
        return scene.wcsph.neighbor_skin

    def solve_pressure(self, dt: float) -> tuple:
        """Nothing left: the equation of state ran in the density pass (``_after_density``)
        and the pressure acceleration in ``forces_pass``, which read only the density."""
        return dt, 0

    @ti.func
    def forces_pass(self, nu, nu_b, g_scale, dt):
        """Wall pressure, then one loop: non-pressure and pressure acceleration of each
        fluid particle (both read only what the density pass and the walls wrote)."""
        self.boundary.extrapolate_pass(g_scale)
        s = self.state
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            s.a[i], self.a_p[i] = self.forces_at(i, nu, nu_b, g_scale)

    def prepare(self) -> None:
        if self.continuity:
            x = self.state.x.to_numpy()[: self.n_fluid]
            rho = np.full(self.state.n + 1, self.rho0)
            if self.scene.physics.gravity_ramp == 0:  # a ramp starts without gravity: at rho0
                rho[: self.n_fluid] = self.hydrostatic_density(x)
            self.state.rho.from_numpy(rho.astype(self.state.rho.to_numpy().dtype))
        super().prepare()

    def hydrostatic_density(self, x: np.ndarray) -> np.ndarray:
        """kg/m^3 at rest under gravity: p = rho0 g d, d the depth below the top of the
        particle's lattice column (the highest fluid particle above it, plus r), and rho
        from the equation of state."""
        up = UP_AXIS
        g = float(np.linalg.norm(self.scene.gravity))
        columns = np.floor(np.delete(x, up, axis=1) / (2.0 * self.radius)).astype(np.int64)
        keys = np.unique(columns, axis=0, return_inverse=True)[1].reshape(-1)
        top = np.full(keys.max() + 1, -np.inf)
        np.maximum.at(top, keys, x[:, up])
        p = self.rho0 * g * (top[keys] + self.radius - x[:, up])
        if self.scene.wcsph.eos == "tait":
            return self.rho0 * (1.0 + p / self.eos_stiffness) ** (1.0 / self.gamma)
        return self.rho0 + p / self.eos_stiffness

    @ti.func
    def pressure_pass(self, dt, g_scale):
        """All pressure work of a step (the perf bench times it alone)."""
        self.boundary.extrapolate_pass(g_scale)
        self.acceleration_pass(self.state.x)

    @ti.func
    def _after_density(self, i):
        s = self.state
        p = self.eos(s.rho[i], self.rho0, self.eos_stiffness, self.gamma)
        if ti.static(self.clamp):
            p = ti.max(p, 0.0)
        s.p[i] = p
