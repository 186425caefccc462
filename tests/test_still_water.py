"""Still water stays still and matches hydrostatics p(y) = rho0 g (H - y), for both
solvers, with boundary particles (Akinci et al. 2012)."""

import numpy as np
import pytest
from helpers import run_scene

from taichi_sph.bench.validation import hydrostatic_fit
from taichi_sph.scene_model import UP_AXIS

SETTLE_S = 1.0  # s of simulated time before measuring


class Record:
    def __init__(self):
        self.max_err_mean = []

    def __call__(self, sim):
        if sim.t > 0.5 * SETTLE_S:
            last = sim.metrics.last
            self.max_err_mean.append(last.density_error_avg)


CASES = [("still_water_2d", "wcsph"), ("still_water_2d", "pcisph"), ("still_water", "wcsph"), ("still_water", "pcisph")]


@pytest.fixture(scope="module", params=CASES, ids=[f"{s}-{v}" for s, v in CASES])
def settled(request):
    rec = Record()
    scene, solver = request.param
    sim = run_scene(scene, solver, SETTLE_S, on_step=rec)
    return sim, rec


def test_no_particle_leaves_and_mass_is_conserved(settled):
    sim, _ = settled
    x = sim.state.fluid("x")
    size = np.asarray(sim.scene.tank.size)
    assert np.all(x >= 0) and np.all(x <= size)
    m = sim.state.fluid("m")
    assert len(m) == sim.state.n_fluid and np.all(m == m[0])


def test_kinetic_energy_small(settled):
    sim, _ = settled
    mass = sim.state.n_fluid * float(sim.state.fluid("m")[0])
    potential_scale = mass * 9.81 * sim.scene.fluid_height / 2  # J (J/m in 2D)
    assert sim.kinetic_energy() < 1e-3 * potential_scale


def test_density_error_within_bounds(settled):
    sim, rec = settled
    errors = np.asarray(rec.max_err_mean)
    if sim.solver_name == "wcsph":
        assert errors.max() <= 0.015  # mean compression, every step after settling
    else:
        tol = sim.scene.pcisph.tolerance / 100
        # the density pass at the start of a step sees what the last iteration predicted,
        # plus the last pressure update: a small margin over the tolerance
        assert np.mean(errors) <= 2 * tol and errors.max() <= 5 * tol


def test_bottom_pressure_is_hydrostatic(settled):
    assert_hydrostatic(settled[0])


def assert_hydrostatic(sim):
    x, p = sim.state.fluid("x"), sim.state.fluid("p")
    dim = sim.scene.dim
    up = UP_AXIS
    floor_area = np.prod([s for d, s in enumerate(sim.scene.tank.size) if d != up])
    depth = sim.state.n_fluid * (2 * sim.scene.particles.radius) ** dim / floor_area
    support = sim.solver.support
    fit = hydrostatic_fit(x[:, up], p, 1000.0, 9.81, depth, skin=support, floor=support)
    assert abs(fit.bottom_error) < 0.05, fit
    assert abs(fit.slope_error) < 0.05, fit
    # the row on the floor, whose kernel the wall cuts, carries the pressure above it
    row = x[:, up] < 2 * sim.scene.particles.radius
    exact = 1000.0 * 9.81 * (depth - x[row, up])
    assert abs(p[row].mean() / exact.mean() - 1) < 0.05


def test_pcisph_acoustic_cap_keeps_a_fine_layer_hydrostatic():
    """At r = 5 mm (5,000 particles, twice the depth in particles) the fixed 1 ms cap is
    dt / h = 0.1 s/m, and PCISPH's pressure, rebuilt from 0 each step, is far from the
    hydrostatic field (+89 % at 1 s, -12 % at 2 s, measured with acoustic_cfl = 0); the
    default acoustic cap (dt <= 2 h / c0) keeps it at 3 iterations a step and within 2 %."""
    sim = run_scene("still_water_2d", "pcisph", SETTLE_S, **{"particles.radius": 0.005})
    assert sim.solver.dt_cap == pytest.approx(2.0 * sim.solver.h_s / sim.scene.speed_of_sound)
    assert sim.summary()["dt_max"] <= sim.solver.dt_cap * (1 + 1e-6)
    assert_hydrostatic(sim)
