"""Small helpers for tests: run a scene to a time and keep what the assertions need."""

from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation


def run_scene(name: str, solver: str, until: float, on_step=None, **overrides):
    scene = load_scene(name, overrides)
    sim = Simulation(scene, solver=solver)
    sim.run(until, on_step=on_step)
    return sim
