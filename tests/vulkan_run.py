"""Runs the 2D dam break on Taichi's Vulkan backend twice from one start and prints what
test_gpu_path compares, as JSON: ``python tests/vulkan_run.py SOLVER SIM_TIME``. Its own
process, since a process holds one Taichi backend (the tests' is the CPU). Exit 2 where
Taichi cannot start Vulkan."""

import json
import sys

from taichi_sph.args import InputError
from taichi_sph.backend import init_taichi

RADIUS = 0.01  # m: 1,250 fluid particles
FRAME_DT = 0.02  # s between the recorded fronts


def run(sim, until: float) -> dict:
    fronts = []
    sim.run(until, FRAME_DT, on_frame=lambda s: fronts.append(s.front_position()))
    m = sim.metrics
    return {
        "steps": m.steps,
        "fronts": fronts,
        "density_error_avg": m.err_avg_sum / m.steps,
        "iterations": m.iterations_sum,
        "frame": {k: sim.state.fluid(k).tolist() for k in ("x", "v", "rho", "p")},
    }


def main(solver: str, until: float) -> int:
    try:
        init_taichi("vulkan")
    except InputError as exc:
        print(f"vulkan_run: {exc}", file=sys.stderr)
        return 2
    from taichi_sph.scene import load_scene
    from taichi_sph.simulation import Simulation

    sim = Simulation(load_scene("dam_break_2d", {"particles.radius": RADIUS}), solver=solver)
    start = sim.state_dict()
    first = run(sim, until)
    sim.load_state_dict(start)
    second = run(sim, until)
    print(json.dumps({"first": first, "second": second}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], float(sys.argv[2])))
