"""Small helpers for tests: run a scene to a time and keep what the assertions need."""

import time
from pathlib import Path

from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation


def run_scene(name: str, solver: str, until: float, on_step=None, **overrides):
    scene = load_scene(name, overrides)
    sim = Simulation(scene, solver=solver)
    sim.run(until, on_step=on_step)
    return sim


def wait_for(path: Path, proc, timeout: float) -> None:
    """Wait until ``path`` exists while the process ``proc`` is still running."""
    end = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, f"{path} never appeared"
        time.sleep(0.01)
