"""python ours.py OUT.json SIM_TIME CASE SOLVER: taichi_sph's whole first SIM_TIME s of one
perf case (``bench --perf --sim-time``'s row), for time_queue.sh to alternate with the peer."""

import json
import sys

import taichi as ti

ti.init(arch=ti.cpu, log_level=ti.WARN)
from taichi_sph.bench import perf  # noqa: E402

out, sim_time, case, solver = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4]
row = perf.run_perf([case], solvers=(solver,), sim_time=sim_time, log=lambda _: None)[0]
json.dump(row, open(out, "w"), indent=1)
print(
    f"ours {case} {solver} T={sim_time:g} steps {row['steps']} wall_sim {row['wall_s_per_sim_s']:.2f} "
    f"ms/step {row['ms_per_step']:.2f} pst/s {row['particle_steps_per_s'] / 1e6:.2f}M "
    f"err {row['density_error_avg_pct']:.3f}/{row['density_error_step_max_pct']:.2f}"
)
