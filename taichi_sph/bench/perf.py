"""Throughput of the solvers: ``python -m taichi_sph bench --perf``.

For each case (the dam breaks at 2D 5k/20k and 3D 21k/101k/200k fluid particles, and
3D 1M where a GPU runs them)
and solver: compile and warm up, then time a fixed number of steps, split by pass
(grid rebuild, density, non-pressure forces, pressure solve, integrate/health); report
particle-steps/s (PCISPH counting a whole step with all its iterations), wall seconds
per simulated second, and the bytes per particle of every Taichi field. The peer's
numbers (SPlisHSPlasH 2.19, ``peer.py``) are printed beside ours twice: the target
numbers for a 2-core machine, and the peer as timed on a named machine.

With ``--sim-time S`` each case instead runs its first S simulated seconds whole, as the
peer's numbers were taken (1 s): the per-step cost grows as the column spreads and
touches more wall, and PCISPH's iterations follow the flow, so a window of steps at the
start is not the same workload. The density error is then reported as the peer's was
measured (``PEER_ERROR``): compression max(rho/rho0 - 1, 0), its mean and its maximum
over fluid particles, each averaged over the steps.
"""

import math
import time

import numpy as np
import taichi as ti

from .peer import PEER_ERROR, PEER_SOURCES, add_peer_columns, add_peer_front

CASES = {  # name: (scene, particle radius in m)
    "2d_5k": ("dam_break_2d", 0.005),
    "2d_20k": ("dam_break_2d", 0.0025),
    "3d_21k": ("dam_break", 0.011),
    "3d_101k": ("dam_break", 0.00665),
    "3d_200k": ("dam_break", 0.0053),  # 207,646 particles
    "3d_1m": ("dam_break", 0.0031),  # 1,030,400 particles, on a GPU only
}
GPU_CASES = ("3d_1m",)  # run where the backend is a GPU (the full sweep on the CPU leaves them out)
QUICK_CASES = ("2d_5k", "3d_21k")
PASS_REPEATS = 20


def field_bytes(*owners) -> int:
    """Bytes of every Taichi field held as an attribute of the given objects."""
    from taichi.lang.field import Field
    from taichi.lang.matrix import MatrixField
    from taichi.lang.util import to_numpy_type

    seen, total = set(), 0
    for owner in owners:
        for value in vars(owner).values():
            if isinstance(value, Field) and id(value) not in seen:
                seen.add(id(value))
                arr_bytes = np.dtype(to_numpy_type(value.dtype)).itemsize
                per_entry = value.n * value.m if isinstance(value, MatrixField) else 1
                total += arr_bytes * per_entry * int(np.prod(value.shape))
    return total


def pass_times(sim, repeats: int = PASS_REPEATS) -> dict:
    """ms per pass: the fastest of ``repeats`` runs of it alone on the current state (a
    step fuses them into two kernels, so this includes one kernel launch per pass; the
    fastest, since one stall of a shared machine would dominate a mean of 20)."""
    sv = sim.solver
    dt, g = sim.dt, sv.gravity_scale
    delta = sv.delta(dt) if hasattr(sv, "delta") else 0.0
    runs = {
        "grid rebuild": lambda: _grid_pass(sv.grid, sv.state),
        "density": lambda: _density_pass(sv),
        "non-pressure forces": lambda: _nonpressure_pass(sv, sv.viscosity, sv.boundary_viscosity, g),
        "pressure (WCSPH: all; PCISPH: one iteration)": (
            (lambda: sv._iterate(delta, dt, g)) if hasattr(sv, "_iterate") else (lambda: _pressure_pass(sv, dt, g))
        ),
    }
    out = {}
    for name, run in runs.items():
        run()
        ti.sync()
        fastest = math.inf
        for _ in range(repeats):
            start = time.perf_counter()
            run()
            ti.sync()
            fastest = min(fastest, time.perf_counter() - start)
        out[name] = 1000.0 * fastest
    return out


def _grid_pass(grid, state) -> None:
    grid.build(state.x, state.n, grid.n_moving[None])


@ti.kernel
def _density_pass(sv: ti.template()):
    sv.density_pass()


@ti.kernel
def _nonpressure_pass(sv: ti.template(), nu: float, nu_b: float, g: float):
    sv.nonpressure_pass(nu, nu_b, g)


@ti.kernel
def _pressure_pass(sv: ti.template(), dt: float, g: float):
    sv.pressure_pass(dt, g)


def _row(sim, steps: int, wall: float, sim_s: float, setup_s: float, rebuilds: int) -> dict:
    """What both modes report of ``steps`` steps taking ``wall`` s over ``sim_s`` s, of
    which ``rebuilds`` rebuilt the grid and neighbour lists."""
    n = sim.state.n_fluid
    return {
        "solver": sim.solver_name,
        "dim": sim.scene.dim,
        "fluid_particles": n,
        "boundary_particles": sim.state.n_boundary,
        "steps": steps,
        "compile_and_warmup_s": setup_s,
        "ms_per_step": 1000.0 * wall / steps,
        "particle_steps_per_s": n * steps / wall,
        "wall_s_per_sim_s": wall / sim_s if sim_s > 0 else float("inf"),
        "dt_mean": sim_s / steps,
        "steps_per_rebuild": steps / max(rebuilds, 1),
        "bytes_per_particle": field_bytes(sim.state, sim.solver, sim.solver.grid) / sim.state.n,
    }


def measure(scene, solver: str, steps: int, warmup: int) -> dict:
    """Time ``steps`` steps after ``warmup`` (which includes compilation)."""
    from ..simulation import Simulation

    t0 = time.perf_counter()
    sim = Simulation(scene, solver=solver)
    for _ in range(warmup):
        sim.step()
    setup_s = time.perf_counter() - t0
    sv = sim.solver
    sv.phase_times = {}
    m = sim.metrics
    t_sim0, iters0, err0, rebuilds0 = sim.t, m.iterations_sum, m.err_avg_sum, sv.rebuilds
    nonconv0, retries0 = m.nonconverged, m.retries
    start = time.perf_counter()
    sv._lap_start = start
    for _ in range(steps):
        sim.step()
    row = _row(sim, steps, time.perf_counter() - start, sim.t - t_sim0, setup_s, sv.rebuilds - rebuilds0)
    row["ms_per_step_by_phase"] = {k: 1000.0 * v / steps for k, v in sv.phase_times.items()}
    row["density_error_avg_pct"] = 100.0 * (m.err_avg_sum - err0) / steps
    row["pcisph_iterations_avg"] = (m.iterations_sum - iters0) / steps if solver == "pcisph" else None
    row["pcisph_nonconverged_steps"] = m.nonconverged - nonconv0 if solver == "pcisph" else None
    row["pcisph_retries"] = m.retries - retries0 if solver == "pcisph" else None
    row["ms_per_pass_alone"] = pass_times(sim)
    return row


def measure_run(scene, solver: str, sim_time: float) -> dict:
    """The first ``sim_time`` simulated seconds, timed whole after the steps that compile
    the kernels: the first, and with Verlet lists the first on kept lists (a kernel of
    its own); errors and iterations over every step."""
    from ..simulation import Simulation

    t0 = time.perf_counter()
    sim = Simulation(scene, solver=solver)
    sv = sim.solver
    sim.record_front()
    sim.step()
    while sv.skin > 0 and sv.rebuilds == sim.metrics.steps and sim.t < sim_time:
        sim.step()
    setup_s, t_first, steps0, rebuilds0 = time.perf_counter() - t0, sim.t, sim.metrics.steps, sv.rebuilds
    frame_dt, next_frame, front_s = scene.time.frame_dt, scene.time.frame_dt, 0.0
    start = time.perf_counter()
    while sim.t < sim_time - 1e-12 or sim.metrics.steps == steps0:  # at least one timed step
        sim.step()
        if sim.t >= next_frame - 1e-12:  # the front, as the validation bench samples it; not timed
            lap = time.perf_counter()
            sim.record_front()
            next_frame += frame_dt
            front_s += time.perf_counter() - lap
    m = sim.metrics
    wall = time.perf_counter() - start - front_s
    row = _row(sim, m.steps - steps0, wall, sim.t - t_first, setup_s, sv.rebuilds - rebuilds0)
    add_front_error(row, sim)
    row["sim_time_s"] = sim.t
    row["density_error_avg_pct"] = 100.0 * m.err_avg_sum / m.steps
    row["density_error_step_max_pct"] = 100.0 * m.err_max_sum / m.steps
    row["pcisph_iterations_avg"] = m.iterations_sum / m.steps if solver == "pcisph" else None
    row["pcisph_nonconverged_steps"] = m.nonconverged if solver == "pcisph" else None
    row["pcisph_retries"] = m.retries if solver == "pcisph" else None
    return row


def add_front_error(row: dict, sim) -> None:
    """The surge front against Martin & Moyce (1952) as the validation bench measures it
    (``front_rms_pct``, ``front_rms_shifted_pct``: relative RMS over T = 0.8-3.0, i.e.
    t < 0.48 s here), where the run reached the window's end."""
    from .runs import WINDOW_T, add_front, dam_geometry
    from .validation import load_reference

    a, g = dam_geometry(sim.scene)
    if sim.t * math.sqrt(2.0 * g / a) < WINDOW_T[1]:
        return
    errors = {"status": "ok"}
    add_front(errors, sim, {"": load_reference()})
    row.update({k: v for k, v in errors.items() if k.startswith("front_rms")})


def run_perf(
    cases, solvers=("wcsph", "pcisph"), steps: int = 200, warmup: int = 20, sim_time: float | None = None, log=print
) -> list[dict]:
    """One row per case and solver: a window of ``steps`` after ``warmup``, or with
    ``sim_time`` the whole first ``sim_time`` s (``measure_run``)."""
    from ..scene import load_scene
    from ..solvers.base import Diverged

    rows = []
    for case in cases:
        scene_name, radius = CASES[case]
        scene = load_scene(scene_name, {"particles.radius": radius})
        for solver in solvers:
            try:
                result = measure_run(scene, solver, sim_time) if sim_time else measure(scene, solver, steps, warmup)
                row = {"case": case, "status": "ok", **result}
            except Diverged as exc:  # a result, not a crash
                row = {"case": case, "solver": solver, "status": "diverged", "reason": str(exc)}
                log(f"{case:8s} {solver:6s} diverged: {exc}")
                rows.append(row)
                continue
            add_peer_columns(row)
            if (case, solver) in PEER_ERROR:
                err = PEER_ERROR[(case, solver)]
                row["peer_density_error_avg_pct"], row["peer_density_error_step_max_pct"], row["peer_dt_mean"] = err
            if "front_rms_pct" in row:  # (a whole run that reached the window's end)
                add_peer_front(row)
            rows.append(row)
            log(format_row(row))
    return rows


def format_row(r: dict) -> str:
    phases = ""
    if "ms_per_pass_alone" in r:
        phases = " [ms alone: " + " ".join(f"{k.split()[0]}={v:.2f}" for k, v in r["ms_per_pass_alone"].items()) + "]"
    elif "density_error_step_max_pct" in r:
        phases = f" step-max err={r['density_error_step_max_pct']:.2f}%"
    if "front_rms_pct" in r:
        phases += f" front rms={r['front_rms_pct']:.1f}% ({r['front_rms_shifted_pct']:.1f}% shifted)"
    peer = ""
    for prefix, ratio, label, _ in PEER_SOURCES:
        if f"{prefix}_particle_steps_per_s" in r:
            peer += (
                f" | {label} {r[f'{prefix}_particle_steps_per_s'] / 1e6:.2f} M, {r[f'{prefix}_wall_s_per_sim_s']:.1f} s/s"
                f" -> x{r[f'{ratio}_particle_steps']:.2f} particle-steps, x{r[f'{ratio}_wall_per_sim_s']:.2f} wall"
            )
        if f"{prefix}_dfsph_wall_s_per_sim_s" in r:
            peer += f", its DFSPH {r[f'{prefix}_dfsph_wall_s_per_sim_s']:.1f} s/s"
    if "peer_density_error_avg_pct" in r:
        peer += f", peer err={r['peer_density_error_avg_pct']:.3f}%/{r['peer_density_error_step_max_pct']:.2f}%"
    for prefix, label in (("peer_front", "peer front"), ("peer_dfsph_front", "its DFSPH front")):
        if f"{prefix}_rms_pct" in r:
            peer += f", {label} {r[f'{prefix}_rms_pct']:.1f}% ({r[f'{prefix}_rms_shifted_pct']:.1f}%)"
    its = f" it={r['pcisph_iterations_avg']:.1f}" if r["pcisph_iterations_avg"] else ""
    return (
        f"{r['case']:8s} {r['solver']:6s} N={r['fluid_particles']:7d}+{r['boundary_particles']:6d} "
        f"{r['ms_per_step']:8.2f} ms/step {r['particle_steps_per_s'] / 1e6:6.2f} M p-steps/s "
        f"{r['wall_s_per_sim_s']:8.1f} s/s dt={r['dt_mean']:.2e}{its} rebuild/{r['steps_per_rebuild']:.1f} err={r['density_error_avg_pct']:.3f}% "
        f"{r['bytes_per_particle']:.0f} B/p{phases}{peer}"
    )


def scaling_chart(rows: list[dict], path) -> None:
    """Time per step against particle count, log-log, with a slope-1 guide; each
    solver and dimension labelled with its fitted slope."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for dim in (2, 3):
        for solver, marker in (("wcsph", "o"), ("pcisph", "s")):
            pts = sorted(
                (r["fluid_particles"], r["ms_per_step"]) for r in rows if r["dim"] == dim and r["solver"] == solver
            )
            if pts:
                n, ms = np.array(pts).T
                label = f"{solver.upper()} {dim}D"
                if len(pts) > 1:  # the least-squares slope of log time against log count
                    label += f" (slope {np.polyfit(np.log(n), np.log(ms), 1)[0]:.2f})"
                ax.loglog(n, ms, marker=marker, label=label)
    ok = [r for r in rows if r["status"] == "ok"]
    all_n = np.array([r["fluid_particles"] for r in ok], float)
    if len(all_n):
        ref = min(ok, key=lambda r: r["fluid_particles"])
        guide = np.array([all_n.min(), all_n.max()])
        ax.loglog(guide, ref["ms_per_step"] * guide / ref["fluid_particles"], "k--", lw=1, label="slope 1")
    ax.set_xlabel("fluid particles")
    ax.set_ylabel("wall ms per step")
    ax.set_title("Scaling (CPU)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
