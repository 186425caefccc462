"""PCISPH: Solenthaler & Pajarola 2009, "Predictive-Corrective Incompressible SPH".

Per step (Algorithm 1): p = 0, a_p = 0; loop { predict v*, x* from non-pressure plus
current pressure acceleration; rho* by the shared density pass at x*; p += delta
(rho* - rho0); a_p from p } while the density error exceeds the tolerance or fewer than
``min_iterations`` ran, stopping at ``max_iterations``. delta (eq. 8) is evaluated once
on a prototype particle with a filled lattice neighbourhood and scales as 1/dt^2.
The report's fixed 3 iterations is min_iterations = max_iterations = 3.
"""

import math

import taichi as ti

from .smoothing import lattice_sums
from .solver import Solver


@ti.data_oriented
class PCISPH(Solver):
    name = "pcisph"
    uses_sound_speed = False  # the step is bounded by velocity and force only

    def __init__(self, scene, state, boundary, deterministic: bool = True):
        super().__init__(scene, state, boundary, deterministic)
        self.params = scene.pcisph
        self.clamp = self.params.clamp_pressure
        n = max(state.n, 1)
        self.x_pred = ti.Vector.field(self.dim, float, n)
        self.rho_pred = ti.field(float, n)
        self.x_pred.copy_from(state.x)  # boundary particles never move
        self.mass = float(state.m.to_numpy()[0]) if state.n_fluid else 0.0
        sums = lattice_sums(self.W, self.dim, 2.0 * self.radius)
        self.prototype = -sums["grad_sq"] - sums["grad_dot"]  # denominator of eq. 8
        self.last_iterations = 0
        self.last_error = 0.0
        self.last_converged = True

    def delta(self, dt: float) -> float:
        """delta = -1 / (beta (-sum grad W . sum grad W - sum grad W . grad W)),
        beta = 2 dt^2 m^2 / rho0^2 (eqs. 7-8)."""
        beta = 2.0 * dt * dt * self.mass**2 / self.rho0**2
        return -1.0 / (beta * self.prototype)

    def solve_pressure(self, dt: float) -> None:
        tol = self.params.tolerance / 100.0
        use_max = self.params.error_measure == "max"
        delta = self.delta(dt)
        if self.params.warm_start:
            self.pressure_accel(self.state.x)
        else:
            self.reset_pressure()
        iterations, error = 0, math.inf
        while (error > tol or iterations < self.params.min_iterations) and iterations < self.params.max_iterations:
            self.predict(dt)
            self.compute_density(self.x_pred, self.rho_pred)
            err_mean, err_max = self.correct_pressure(delta)
            error = err_max if use_max else err_mean / max(self.n_fluid, 1)
            self.pressure_accel(self.state.x)
            iterations += 1
        self.last_iterations, self.last_error = iterations, error
        self.last_converged = error <= tol

    @ti.func
    def _p_over_rho2(self, j):
        return self.state.p[j] / (self.rho0 * self.rho0)  # the form delta is derived for

    @ti.kernel
    def reset_pressure(self):
        for i in range(self.n_fluid):
            self.state.p[i] = 0.0
            self.a_p[i] = ti.Vector.zero(float, self.dim)

    @ti.kernel
    def predict(self, dt: float):
        s = self.state
        for i in range(self.n_fluid):
            v = s.v[i] + dt * (s.a[i] + self.a_p[i])
            x, _ = self.boundary.collide(s.x[i] + dt * v, v)
            self.x_pred[i] = x

    @ti.kernel
    def correct_pressure(self, delta: float) -> ti.types.vector(2, float):
        err_sum, err_max = 0.0, 0.0
        for i in range(self.n_fluid):
            rho_err = self.rho_pred[i] - self.rho0
            p = self.state.p[i] + delta * rho_err
            if ti.static(self.clamp):
                p = ti.max(p, 0.0)
            self.state.p[i] = p
            e = ti.max(rho_err / self.rho0, 0.0)
            err_sum += e
            ti.atomic_max(err_max, e)
        return ti.Vector([err_sum, err_max])
