"""PCISPH: delta from an independent lattice computation, iteration bounds, and
non-converged steps counted, never hidden."""

import math

import numpy as np
import pytest

from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation


def cubic_spline_grad(r_vec, h, dim):
    r = np.linalg.norm(r_vec)
    if r == 0 or r >= h:
        return np.zeros(dim)
    q = r / h
    sigma = 40 / (7 * math.pi * h**2) if dim == 2 else 8 / (math.pi * h**3)
    dw = 6 * (3 * q * q - 2 * q) if q <= 0.5 else -6 * (1 - q) ** 2
    return sigma * dw / h * r_vec / r


def independent_delta(dim, r=0.01, dt=1e-3, rho0=1000.0):
    spacing, h = 2 * r, 4 * r
    m = rho0 * spacing**dim
    k = range(-3, 4)
    grads = [cubic_spline_grad(-spacing * np.array(idx, float), h, dim) for idx in np.ndindex(*(7,) * dim)]
    grads = [cubic_spline_grad(-spacing * (np.array(idx) - 3.0), h, dim) for idx in np.ndindex(*(7,) * dim)]
    g = np.sum(grads, axis=0)
    gg = sum(float(v @ v) for v in grads)
    beta = 2 * dt**2 * m**2 / rho0**2
    del k
    return -1.0 / (beta * (-(g @ g) - gg)), m


@pytest.mark.parametrize("dim", [2, 3])
def test_delta_matches_independent_lattice_sum(dim):
    name = "still_water_2d" if dim == 2 else "still_water"
    scene = load_scene(name, {"particles.radius": 0.01} if dim == 2 else {"particles.radius": 0.025})
    sim = Simulation(scene, solver="pcisph")
    solver = sim.solver
    want, m_lattice = independent_delta(dim, r=scene.particles.radius)
    # the solver's mass carries the kernel's lattice correction; delta scales as 1/m^2
    got = solver.delta(1e-3) * (solver.mass / m_lattice) ** 2
    assert got == pytest.approx(want, rel=1e-4)
    assert solver.delta(2e-3) == pytest.approx(solver.delta(1e-3) / 4, rel=1e-9)  # delta ~ 1/dt^2


@pytest.fixture(scope="module")
def small_dam():
    return load_scene("dam_break_2d", {"particles.radius": 0.01})


def iterations_per_step(scene, steps):
    sim = Simulation(scene, solver="pcisph")
    its = []
    for _ in range(steps):
        sim.step()
        its.append(sim.solver.last_iterations)
    return sim, its


def test_min_and_max_iterations_respected(small_dam):
    import dataclasses

    scene = dataclasses.replace(
        small_dam, pcisph=dataclasses.replace(small_dam.pcisph, min_iterations=4, max_iterations=7)
    )
    sim, its = iterations_per_step(scene, 30)
    assert min(its) >= 4 and max(its) <= 7
    assert sim.metrics.iterations_max == max(its)


def test_nonconverged_steps_are_counted(small_dam):
    import dataclasses

    scene = dataclasses.replace(
        small_dam, pcisph=dataclasses.replace(small_dam.pcisph, tolerance=1e-6, min_iterations=3, max_iterations=3)
    )
    sim, its = iterations_per_step(scene, 10)
    s = sim.summary()
    assert its == [3] * 10
    assert s["pcisph_nonconverged_steps"] == 10 and s["pcisph_nonconverged_share"] == 1.0
