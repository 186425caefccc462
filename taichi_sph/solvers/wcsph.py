"""WCSPH: Becker & Teschner 2007, "Weakly compressible SPH for free surface flows".

Pressure from an equation of state, then one pressure-acceleration pass. The Tait
equation (eq. 7) p = B ((rho/rho0)^gamma - 1), B = rho0 c^2 / gamma, with c chosen so
density varies about 1 % (sec. 3); the report's linear EOS p = k (rho - rho0) is the
option ``eos = "linear"``.
"""

import taichi as ti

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
