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
        self.mass = float(state.m.to_numpy()[0]) if state.n_fluid else 0.0
        sums = lattice_sums(self.W, self.dim, 2.0 * self.radius)
        self.prototype = -sums["grad_sq"] - sums["grad_dot"]  # denominator of eq. 8
        self.last_iterations = 0
        self.last_error = 0.0
        self.last_converged = True

    def prepare(self) -> None:
        super().prepare()
        self.x_pred.copy_from(self.state.x)  # walls never move: their predicted positions hold

    def delta(self, dt: float) -> float:
        """delta = -1 / (beta (-sum grad W . sum grad W - sum grad W . grad W)),
        beta = 2 dt^2 m^2 / rho0^2 (eqs. 7-8)."""
        beta = 2.0 * dt * dt * self.mass**2 / self.rho0**2
        return -1.0 / (beta * self.prototype)

    def solve_pressure(self, dt: float) -> None:
        """The step's first kernel reset p (or kept it: warm start) and made the first
        prediction (``pressure_pass``); each call of ``_iterate`` is one iteration."""
        tol = self.params.tolerance / 100.0
        use_max = self.params.error_measure == "max"
        delta = self.delta(dt)
        iterations, error = 0, math.inf
        while (error > tol or iterations < self.params.min_iterations) and iterations < self.params.max_iterations:
            err_sum, err_max = self._iterate(delta, dt, self.gravity_scale)
            error = err_max if use_max else err_sum / max(self.n_fluid, 1)
            iterations += 1
        self.last_iterations, self.last_error = iterations, error
        self.last_converged = error <= tol

    @ti.func
    def pressure_pass(self, dt, g_scale):
        if ti.static(self.params.warm_start):
            self.boundary.extrapolate_pass(g_scale)
        else:
            for i in range(self.state.n):  # walls too: the first prediction has no pressure at all
                self.state.p[i] = 0.0
        self.predict_pass(dt)

    @ti.kernel
    def _iterate(self, delta: float, dt: float, g_scale: float) -> ti.types.vector(2, float):
        """rho* at x*, p += delta (rho* - rho0); wall pressure; a_p and the next x*."""
        err = self.correct_pass(delta)
        self.boundary.extrapolate_pass(g_scale)
        self.predict_pass(dt)
        return err

    @ti.func
    def _p_over_rho2(self, j):
        return self.state.p[j] / (self.rho0 * self.rho0)  # the form delta is derived for

    @ti.func
    def predict_pass(self, dt):
        """a_p from the current pressure, then v* = v + dt (a + a_p), x* = x + dt v*."""
        s = self.state
        for i in range(self.n_fluid):
            a_p = self.pressure_accel_at(i, s.x)
            self.a_p[i] = a_p
            v = s.v[i] + dt * (s.a[i] + a_p)
            x, _ = self.boundary.collide(s.x[i] + dt * v, v)
            self.x_pred[i] = x

    @ti.func
    def correct_pass(self, delta):
        """rho* at x* by the shared density pass, then p += delta (rho* - rho0) (eq. 9);
        the sum and max over fluid of max(rho*/rho0 - 1, 0)."""
        err_sum, err_max = 0.0, 0.0
        for i in range(self.n_fluid):
            rho_pred, _ = self.density_at(i, self.x_pred)
            self.rho_pred[i] = rho_pred
            rho_err = rho_pred - self.rho0
            p = self.state.p[i] + delta * rho_err
            if ti.static(self.clamp):
                p = ti.max(p, 0.0)
            self.state.p[i] = p
            e = ti.max(rho_err / self.rho0, 0.0)
            err_sum += e
            ti.atomic_max(err_max, e)
        return ti.Vector([err_sum, err_max])
