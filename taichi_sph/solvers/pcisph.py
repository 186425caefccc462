"""PCISPH: Solenthaler & Pajarola 2009, "Predictive-Corrective Incompressible SPH".

Per step (Algorithm 1): p = 0, a_p = 0; loop { predict v*, x* from non-pressure plus
current pressure acceleration; rho* by the shared density pass at x*; p += delta
(rho* - rho0); a_p from p } while the density error exceeds the tolerance or fewer than
``min_iterations`` ran, stopping at ``max_iterations``. delta (eq. 8) is evaluated once
on a prototype particle with a filled lattice neighbourhood and scales as 1/dt^2.
The report's fixed 3 iterations is min_iterations = max_iterations = 3.

A step whose loop ends above the tolerance at ``max_iterations`` is redone with the
fluid's pressure reset to 0 and half its dt, up to ``step_retries`` times (adaptive dt
only, and only where the tolerance is a goal: min_iterations < max_iterations); nothing
moved before the integration, so nothing else is undone. A step still above it is kept
and counted. A step whose prediction moves a fluid particle more than ``max_shift``
smoothing lengths is redone the same way: the loop takes every pressure gradient and
neighbour at x(t) (sec. 3), which holds only for small moves, and a particle wedged
between a wall and an oncoming jet can meet the tolerance by being shot through its
neighbours (2D dam break at the lid, t = 0.64 s: 44 m/s, 1.55 h in one step).

A solve whose loop ends above the tolerance with its error more than DIVERGED_GROWTH
times its start has diverged: the update ``p += delta (rho* - rho0)`` overshoots. That
happens for wide kernels in 3D: delta is the inverse of one particle's response, and over
a wide neighbourhood the coupled responses of the neighbours add up in the worst
long-wave mode, whose error an iteration multiplies by 1 - lambda with lambda above 2 (a
mode analysis of the lattice: docs/methods.md, PCISPH). A smaller dt cannot help there,
delta scaling as 1/dt^2; the step is redone at the same dt with ``relaxation``, which
multiplies delta (1: the paper's), halved down to MIN_RELAXATION. Like the half-dt redo,
only with adaptive dt and a tolerance goal, from the same ``step_retries``. The mode
grows where the fluid is a dense lattice-like block, as a column is in its first steps;
once the flow has stirred it the paper's delta converges again, and a halved one leaves
the pressure noisier (the box's P1 at r = 10 mm: docs/methods.md, PCISPH). So after
``recover_after`` steps without a redo since it last changed, the relaxation is doubled
back (up to 1); a raised one that diverges within that many steps is halved again and the
wait doubles (a 6r column, which diverges at the paper's delta throughout, tries it
ever more rarely).

``warm_start`` (not in the paper): a step starts from that fraction of the last step's
pressure instead of 0, as IISPH starts from 0.5 p(t - dt) (Ihmsen et al. 2014).

One change of order, ``final_check`` (default): Algorithm 1 computes one more pressure
force after the last measured error and advances with it, unchecked; here the loop
ends right after measuring, so the step advances to the very x* whose error met the
tolerance (an iteration is still one pressure force applied; the first error is
measured on the prediction without pressure). ``final_check = false`` is the paper's
order.
"""

import math

import taichi as ti

from ..scan import ordered_sum
from ..smoothing import lattice_sums
from .base import Solver

DIVERGED_GROWTH = 2.0  # a loop ending above its starting error by this factor has diverged
MIN_RELAXATION = 0.125  # delta's smallest factor; below, a diverging solve halves dt instead
RECOVER_STEPS = 50  # steps without a redo before a halved relaxation is doubled back (at first)


@ti.data_oriented
class PCISPH(Solver):
    name = "pcisph"
    uses_sound_speed = False  # the step is bounded by velocity and force only

    def __init__(self, scene, state, boundary):
        super().__init__(scene, state, boundary)
        self.params = scene.pcisph
        self.clamp = self.params.clamp_pressure
        self.warm = self.params.warm_start > 0
        # a step that ends above the tolerance is redone at half dt only where the
        # tolerance is a goal (not min = max iterations) and dt is the solver's own
        p = self.params
        self.max_retries = p.step_retries if p.min_iterations < p.max_iterations and scene.time.dt == 0 else 0
        self.checks_shift = p.max_shift > 0 and self.max_retries > 0
        self.max_shift_sq = (p.max_shift * self.h_s) ** 2  # m^2
        self.last_shift_sq = 0.0  # m^2, the largest |x* - x|^2 of the last solve (where checked)
        n = max(state.n, 1)
        self.x_pred = ti.Vector.field(self.dim, float, state.n + 1)  # (the ghost slot included: lists read it)
        self.rho_pred = ti.field(float, n)
        if self.params.final_check:
            self.p_applied = ti.field(float, n)  # p before the last update: the one whose force moved x*
        self.mass = float(state.m.to_numpy()[0]) if state.n_fluid else 0.0
        sums = lattice_sums(self.W, self.dim, 2.0 * self.radius)
        self.prototype = -sums["grad_sq"] - sums["grad_dot"]  # denominator of eq. 8
        self.last_iterations = 0
        self.redone_iterations = 0  # iterations of the last step's solves that were redone
        self.relaxation = 1.0  # multiplies delta: halved when a solve diverges (>= MIN_RELAXATION)
        self.calm_steps = 0  # steps without a redo since the relaxation last changed (see _recover)
        self.recover_after = RECOVER_STEPS  # calm steps before the relaxation is doubled back
        self.raised = False  # whether the relaxation was raised fewer than recover_after steps ago
        self.last_diverged = False
        self.last_error = 0.0
        self.last_converged = True

    def step_cap(self, scene) -> float:
        """``time.dt_max``, and with ``acoustic_cfl`` > 0 (default 2) at most acoustic_cfl
        h / c0. The loop's pressure falls short of the hydrostatic field once dt / h
        passes a bound (still water, 2D, r = 5, 10 and 11.4 mm: dt / h sets the error,
        not dt alone), and the compression a step must undo grows as g H (dt / h)^2:
        c0 = 10 sqrt(2 g H) carries the column's height H (no gravity: c0 = 0, no
        column to hold up, no cap)."""
        cap = scene.time.dt_max
        if scene.pcisph.acoustic_cfl > 0 and self.c > 0:
            cap = min(cap, scene.pcisph.acoustic_cfl * self.h_s / self.c)
        return cap

    def prepare(self) -> None:
        super().prepare()
        self.x_pred.copy_from(self.state.x)  # walls (and the ghost) never move: their predicted positions hold

    def delta(self, dt: float) -> float:
        """delta = -1 / (beta (-sum grad W . sum grad W - sum grad W . grad W)),
        beta = 2 dt^2 m^2 / rho0^2 (eqs. 7-8)."""
        beta = 2.0 * dt * dt * self.mass**2 / self.rho0**2
        return -self.relaxation / (beta * self.prototype)

    def solve_pressure(self, dt: float) -> tuple:
        """The predict-correct loop (``predict_correct``); a solve that ``redo_wanted``
        rejects is thrown away and the step started again (nothing has moved yet: x and v
        are as they were) at half the dt, or, where the loop diverged, at the same dt with
        half the relaxation. Returns (dt taken, redos)."""
        retries, self.redone_iterations = 0, 0
        self.predict_correct(dt)
        while self.redo_wanted(retries):
            retries += 1
            if self.last_diverged and self.relaxation > MIN_RELAXATION:
                if self.raised:  # raised too soon: wait twice as long before the next try
                    self.recover_after *= 2
                self.relaxation *= 0.5
                self.raised, self.calm_steps = False, 0
            else:
                dt *= 0.5
            self._restart(self.viscosity, self.boundary_viscosity, self.gravity_scale, dt)
            self.predict_correct(dt)
        if retries == 0:
            self._recover()
        return dt, retries

    def _recover(self) -> None:
        """One more step without a redo: after ``recover_after`` of them since the
        relaxation last changed, a raise has held and a halved relaxation is doubled back
        (at most to 1)."""
        self.calm_steps += 1
        if self.calm_steps >= self.recover_after:
            self.calm_steps, self.raised = 0, False
            if self.relaxation < 1.0:
                self.relaxation, self.raised = min(1.0, 2.0 * self.relaxation), True

    def predict_correct(self, dt: float) -> None:
        """The step's first kernel set the starting p (``_after_density``) and made the
        first prediction (``forces_pass``); each ``_iterate`` is one iteration, until the
        density error is at most the tolerance and ``min_iterations`` ran, or
        ``max_iterations`` did."""
        tol = self.params.tolerance / 100.0
        delta = self.delta(dt)
        lo, hi = self.params.min_iterations, self.params.max_iterations
        iterations = 0
        error = self._measure(delta) if self.params.final_check else math.inf
        first = error
        while (error > tol or iterations < lo) and iterations < hi:
            error = self._iterate(delta, dt, self.gravity_scale)
            iterations += 1
            first = error if first == math.inf else first
        if self.checks_shift:
            self.last_shift_sq = self._max_shift_sq()
        self.last_iterations, self.last_error = iterations, error
        self.last_converged = error <= tol
        # (not <=: a NaN error counts as grown)
        self.last_diverged = not self.last_converged and not error <= DIVERGED_GROWTH * first

    def redo_wanted(self, retries: int) -> bool:
        """Whether the solve just done is rejected, after ``retries`` redos: it ended above
        the tolerance at ``max_iterations``, or its prediction moved a particle more than
        ``max_shift`` h; at most ``step_retries`` times."""
        overshot = self.checks_shift and self.last_shift_sq > self.max_shift_sq
        if (self.last_converged and not overshot) or retries >= self.max_retries:
            return False
        self.redone_iterations += self.last_iterations
        return True

    @ti.kernel
    def _restart(self, nu: float, nu_b: float, g_scale: float, dt: float):
        """A redo's start: fluid pressure 0 (as Algorithm 1 starts), then ``forces_pass``
        at the new dt."""
        self.zero_pressure_pass()
        self.forces_pass(nu, nu_b, g_scale, dt)

    @ti.func
    def zero_pressure_pass(self):
        """Fluid pressure 0."""
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            self.state.p[i] = 0.0

    @ti.func
    def forces_pass(self, nu, nu_b, g_scale, dt):
        """Non-pressure acceleration and the first prediction in one loop: from the
        pressure the density pass left (``_after_density``): 0 as in Algorithm 1, so
        a_p = 0 and nothing reads a neighbour's p, or the warm start's (walls get
        theirs before the first use)."""
        if ti.static(self.warm):
            self.boundary.extrapolate_pass(g_scale)
        s = self.state
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            s.a[i] = self.nonpressure_at(i, nu, nu_b, g_scale)
            self._first_prediction(i, dt)

    @ti.func
    def _first_prediction(self, i, dt):
        a_p = ti.Vector.zero(float, self.dim)
        if ti.static(self.warm):
            a_p = self.pressure_accel_at(i, self.state.x)
        self._predict_one(i, a_p, dt)

    @ti.func
    def _after_density(self, i):
        """The step's starting pressure, set in the density pass so that every p is set
        before the forces pass reads a neighbour's: 0, or the warm start's fraction of
        the pressure that acted in the last step."""
        if ti.static(self.warm):
            self.state.p[i] *= self.params.warm_start
        else:
            self.state.p[i] = 0.0

    @ti.kernel
    def _measure(self, delta: float) -> float:
        return self.measure(delta)

    @ti.kernel
    def _iterate(self, delta: float, dt: float, g_scale: float) -> float:
        return self.iteration(delta, dt, g_scale)

    @ti.kernel
    def _max_shift_sq(self) -> float:
        return self.max_shift_sq_pass()

    @ti.func
    def max_shift_sq_pass(self):
        """The largest |x* - x|^2 over fluid: how far the prediction moves a particle."""
        shift_sq = 0.0
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            ti.atomic_max(shift_sq, (self.x_pred[i] - self.state.x[i]).norm_sqr())
        return shift_sq

    @ti.func
    def iteration(self, delta, dt, g_scale):
        """One pressure force applied to the prediction: wall pressure, a_p and x* from
        the current p, then rho* at x* and p += delta (rho* - rho0). Algorithm 1's order
        (``final_check = false``) corrects first, so the step ends at an x* made by a
        force computed after the last error was measured. Returns that error."""
        error = 0.0
        if ti.static(self.params.final_check):
            self.boundary.extrapolate_pass(g_scale)
            self.predict_pass(dt)
            error = self.measure(delta)
        else:
            error = self.measure(delta)
            self.boundary.extrapolate_pass(g_scale)
            self.predict_pass(dt)
        return error

    @ti.func
    def measure(self, delta):
        """rho* at x*, p += delta (rho* - rho0); the density error: max or mean over
        fluid of max(rho*/rho0 - 1, 0), the mean summed in a fixed order, so that the
        loop stops after the same iterations in every run."""
        error = self.correct_pass(delta)
        if ti.static(self.params.error_measure == "mean"):
            n = self.n_fluid
            error = ordered_sum(self._predicted_compression, n, self.sum_block, self.partial_sums) / ti.max(n, 1)
        return error

    @ti.func
    def _predicted_compression(self, i):
        return ti.max(self.rho_pred[i] / self.rho0 - 1.0, 0.0)

    @ti.func
    def _p_over_rho2(self, j):
        return self.state.p[j] / (self.rho0 * self.rho0)  # the form delta is derived for

    @ti.func
    def _after_integrate(self, i):
        if ti.static(self.params.final_check):  # the last measure updated p once more: keep the p that acted
            self.state.p[i] = self.p_applied[i]

    @ti.func
    def predict_pass(self, dt):
        """a_p from the current pressure at x(t) (sec. 3), then v* = v + dt (a + a_p),
        x* = x + dt v*. The kernel gradients are computed anew each iteration: kept per
        list slot, the forces pass that wrote them could not run as a SIMD loop, which
        costs more than recomputing them."""
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            self._predict_one(i, self.pressure_accel_at(i, self.state.x), dt)

    @ti.func
    def _predict_one(self, i, a_p, dt):
        s = self.state
        self.a_p[i] = a_p
        v = s.v[i] + dt * (s.a[i] + a_p)
        x, _ = self.boundary.collide(s.x[i] + dt * v, v)
        self.x_pred[i] = x

    @ti.func
    def correct_pass(self, delta):
        """rho* at x* by the shared density pass, then p += delta (rho* - rho0) (eq. 9);
        returns the max over fluid of max(rho*/rho0 - 1, 0)."""
        err_max = 0.0
        ti.loop_config(serialize=self.grid.serial_passes)
        for i in range(self.n_fluid):
            rho_pred, _ = self.density_at(i, self.x_pred)
            self.rho_pred[i] = rho_pred
            rho_err = rho_pred - self.rho0
            if ti.static(self.params.final_check):
                self.p_applied[i] = self.state.p[i]
            p = self.state.p[i] + delta * rho_err
            if ti.static(self.clamp):
                p = ti.max(p, 0.0)
            self.state.p[i] = p
            ti.atomic_max(err_max, ti.max(rho_err / self.rho0, 0.0))
        return err_max
