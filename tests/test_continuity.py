"""WCSPH with the continuity equation and delta-SPH density diffusion
(``wcsph.density = "continuity"``): still water starts and stays hydrostatic, mass and
particles are kept, and the option costs the summation default nothing."""

import numpy as np
import pytest
from helpers import run_scene
from test_still_water import assert_hydrostatic

from taichi_sph.scene import SceneError, load_scene
from taichi_sph.scene_model import UP_AXIS

SETTLE_S = 1.0


@pytest.fixture(scope="module")
def still(taichi_cpu):
    return run_scene("still_water_2d", "wcsph", SETTLE_S, **{"wcsph.density": "continuity"})


def test_still_water_is_hydrostatic(still):
    """The same bounds as the kernel-sum density's (test_still_water). Averaged over
    [1, 2] s both densities fit +2.5 % in slope and +1.5 % at the bottom: the continuity
    equation does not change what the pressure gradient balances."""
    assert_hydrostatic(still)


def test_still_water_stays_still_and_keeps_its_mass(still):
    sim = still
    m = sim.state.fluid("m")
    assert np.all(m == m[0])
    x = sim.state.fluid("x")
    assert np.all(x >= 0) and np.all(x <= np.asarray(sim.scene.tank.size))
    potential_scale = m.sum() * 9.81 * sim.scene.fluid_height / 2
    assert sim.kinetic_energy() < 1e-3 * potential_scale
    rho = sim.state.fluid("rho")
    assert abs(rho.mean() / 1000.0 - 1) < 0.01 and rho.min() > 990.0


def test_density_starts_hydrostatic_without_a_gravity_ramp(taichi_cpu):
    """rho0 (1 + rho0 g d / B)^(1/gamma) at depth d below the column's top: the bottom row
    of a 0.5 m layer at rho0 g (H - r) over B = rho0 c^2 / 7."""
    from taichi_sph.simulation import Simulation

    scene = load_scene("still_water_2d", {"wcsph.density": "continuity", "physics.gravity_ramp": 0.0})
    sim = Simulation(scene, solver="wcsph")
    x, rho, p = sim.state.fluid("x"), sim.state.fluid("rho"), sim.state.fluid("p")
    depth = 0.5 - x[:, UP_AXIS]
    B = 1000.0 * scene.speed_of_sound**2 / 7.0
    assert rho == pytest.approx(1000.0 * (1 + 1000.0 * 9.81 * depth / B) ** (1 / 7), rel=1e-5)
    assert p == pytest.approx(1000.0 * 9.81 * depth, rel=1e-3, abs=1.0)


def test_an_unknown_density_is_a_scene_error():
    with pytest.raises(SceneError, match="wcsph.density"):
        load_scene("still_water_2d", {"wcsph.density": "guess"})
    with pytest.raises(SceneError, match="density_diffusion"):
        load_scene("still_water_2d", {"wcsph.density_diffusion": -0.1})


def test_a_restored_state_goes_on_bit_for_bit(taichi_cpu):
    """The integrated density and the dt of its last update are state: a simulation
    restored from a snapshot at 0.05 s reaches 0.1 s with the same x, v, rho and p."""
    from taichi_sph.simulation import Simulation

    overrides = {"wcsph.density": "continuity", "physics.gravity_ramp": 0.0, "particles.radius": 0.02}
    scene = load_scene("dam_break_2d", overrides)
    first = Simulation(scene, solver="wcsph")
    first.run(0.05)
    snapshot = first.state_dict()
    first.run(0.1)
    second = Simulation(scene, solver="wcsph")
    second.load_state_dict(snapshot)
    second.run(0.1)
    for name in ("x", "v", "rho", "p"):
        assert np.array_equal(first.state.fluid(name), second.state.fluid(name)), name
    assert first.t == second.t
