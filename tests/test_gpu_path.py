"""The GPU code path on Taichi's Vulkan backend (Mesa's llvmpipe where no GPU exists):
the 2D dam break at 1,250 particles for both solvers gives the CPU's surge front within
1 % and a density error like the CPU's, and two runs from one start give identical
frames (the parallel sort orders each cell, sums that steer the run are ordered).
Skipped only where Taichi cannot start Vulkan (failed instead under .ci/run, which installs it)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import skip_without_vulkan
from vulkan_run import FRAME_DT, RADIUS

from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation

SIM_TIME = 0.12  # s
SCRIPT = Path(__file__).with_name("vulkan_run.py")


def vulkan_runs(solver: str) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SCRIPT.parents[1]), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, str(SCRIPT), solver, str(SIM_TIME)],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    if done.returncode == 2 and "backend not available" in done.stderr:
        skip_without_vulkan(done.stderr.strip().splitlines()[-1])
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def cpu_run(solver: str) -> dict:
    sim = Simulation(load_scene("dam_break_2d", {"particles.radius": RADIUS}), solver=solver)
    fronts = []
    sim.run(SIM_TIME, FRAME_DT, on_frame=lambda s: fronts.append(s.front_position()))
    m = sim.metrics
    return {"steps": m.steps, "fronts": fronts, "density_error_avg": m.err_avg_sum / m.steps}


@pytest.mark.parametrize("solver", ["wcsph", "pcisph"])
def test_vulkan_matches_the_cpu_and_itself(solver):
    gpu, cpu = vulkan_runs(solver), cpu_run(solver)
    first, second = gpu["first"], gpu["second"]
    for key in ("x", "v", "rho", "p"):  # identical frames, bit for bit
        assert np.array_equal(np.asarray(first["frame"][key]), np.asarray(second["frame"][key])), key
    assert first["steps"] == second["steps"] and first["iterations"] == second["iterations"]
    assert len(first["fronts"]) == len(cpu["fronts"]) == round(SIM_TIME / FRAME_DT) + 1
    np.testing.assert_allclose(first["fronts"], cpu["fronts"], rtol=0.01)
    assert first["steps"] == pytest.approx(cpu["steps"], rel=0.02)
    assert first["density_error_avg"] == pytest.approx(cpu["density_error_avg"], rel=0.10)
