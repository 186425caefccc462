"""PCISPH: delta from an independent lattice computation, iteration bounds, and
non-converged steps counted, never hidden."""

import math

import numpy as np
import pytest

from taichi_sph.checkpoint import load_checkpoint, save_checkpoint
from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation
from taichi_sph.solvers.pcisph import RECOVER_STEPS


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


def iterations_per_step(scene, steps, sim=None):
    sim = sim or Simulation(scene, solver="pcisph")
    its = []
    for _ in range(steps):
        sim.step()
        its.append(sim.solver.last_iterations)
    return sim, its


STANDING_STEPS = 100  # the standing column: the first ~0.09 s
REDO_CHECK_S = 0.15  # s, the window of the max_shift test
PAST_CORNER_S = 0.6  # s, past the corner impact (t = 0.5 s)


@pytest.fixture(scope="module")
def default_run(small_dam):
    """One run of the small dam break with the default PCISPH, read at three times by the
    tests below (one simulation compiles once): (summary and mean iterations after
    STANDING_STEPS steps, redos by REDO_CHECK_S, summary at PAST_CORNER_S)."""
    sim, its = iterations_per_step(small_dam, STANDING_STEPS)
    standing = sim.summary(), float(np.mean(its))
    assert sim.t < REDO_CHECK_S
    sim.run(REDO_CHECK_S)
    redos = sim.summary()["pcisph_retries"]
    sim.run(PAST_CORNER_S)  # raises Diverged on a failed health check
    return standing, redos, sim.summary()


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


def with_pcisph(scene, **changes):
    import dataclasses

    return dataclasses.replace(scene, pcisph=dataclasses.replace(scene.pcisph, **changes))


def test_nonconverged_step_is_redone_at_half_dt(small_dam):
    # a tolerance no step meets: each step is solved at dt, dt/2, dt/4 and dt/8, then kept
    scene = with_pcisph(small_dam, tolerance=1e-6, min_iterations=3, max_iterations=4, step_retries=3)
    sim = Simulation(scene, solver="pcisph")
    taken = []
    for _ in range(3):
        asked = sim.dt
        stats = sim.step()
        assert stats.retries == 3 and stats.dt == pytest.approx(asked / 8, rel=1e-12)
        taken.append(stats.dt)
    assert sim.t == pytest.approx(sum(taken), rel=1e-12)
    s = sim.summary()
    assert s["pcisph_retries"] == 9 and s["pcisph_nonconverged_steps"] == 3  # still counted
    assert s["pcisph_iterations_avg"] == 16 and s["pcisph_iterations_max"] == 4  # 4 solves of 4 a step


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "parallel"])
def test_step_that_moves_a_particle_too_far_is_redone_at_half_dt(small_dam, parallel, monkeypatch, request):
    """max_shift = 0.05 h: a step whose prediction moves a fluid particle more than h / 20
    is redone at half dt (the one-kernel loop of small CPU scenes and the loop of
    per-iteration kernels alike); the default (1 h) redoes none of these steps."""
    from taichi_sph import grid

    if parallel:
        monkeypatch.setattr(grid, "SERIAL_PASSES_MAX", 0)
    p = small_dam.pcisph
    checked = Simulation(with_pcisph(small_dam, max_shift=0.05), solver="pcisph")
    assert checked.solver.grid.serial_passes is not parallel
    redone = 0
    while checked.t < REDO_CHECK_S:  # the front passes 1 m/s at t ~ 0.04 s, where dt_max (1 ms) moves it h / 20
        stats = checked.step()
        sv = checked.solver
        if stats.retries:
            redone += 1
            assert sv.redone_iterations < stats.retries * p.max_iterations  # not all for the tolerance
        assert sv.last_shift_sq <= sv.max_shift_sq or stats.retries == p.step_retries
    assert redone > 20 and checked.summary()["pcisph_nonconverged_steps"] == 0
    if not parallel:
        _, default_redos, _ = request.getfixturevalue("default_run")
        assert default_redos == 0


def test_no_redo_with_a_fixed_dt_or_fixed_iterations(small_dam):
    import dataclasses

    fixed_dt = dataclasses.replace(
        with_pcisph(small_dam, tolerance=1e-6), time=dataclasses.replace(small_dam.time, dt=5e-4)
    )
    fixed_iterations = with_pcisph(small_dam, tolerance=1e-6, min_iterations=3, max_iterations=3)
    for scene, dt in ((fixed_dt, 5e-4), (fixed_iterations, None)):
        sim = Simulation(scene, solver="pcisph")
        asked = sim.dt
        stats = sim.step()
        assert stats.retries == 0 and stats.dt == (dt or asked)


def test_dam_break_survives_the_corner_impact(default_run):
    """1250 particles: at the corner impact (t = 0.5 s) one step's loop diverged (50
    iterations, 7.7 % compression after them) and the run blew up at t = 0.499 s when such
    a step was kept; redone at half dt, every step converges."""
    _, _, s = default_run
    assert s["sim_time"] >= PAST_CORNER_S - 1e-9
    assert s["pcisph_nonconverged_steps"] == 0
    assert s["density_error_avg_pct"] < 0.3 and s["density_error_step_max_avg_pct"] < 1.0  # tolerance: 1 % max
    assert s["pcisph_relaxation"] == 1.0  # no loop diverged: delta kept whole


def test_a_diverging_loop_is_redone_with_half_the_relaxation(tmp_path):
    """In 3D at support 6r the paper's delta overshoots on the column's first steps: the
    lattice's worst mode grows 3.7x an iteration (docs/methods.md, PCISPH). The first solve
    whose error grew to more than twice its start over its loop is redone at the same dt
    with delta halved (measured: step 5; with delta whole the run diverged at step 10).
    After RECOVER_STEPS steps without a redo delta is whole again, and the stirred column
    converges with it (measured: from step 55 to 400 no redo, 3.1 iterations a step)."""
    scene = load_scene("dam_break", {"particles.radius": 0.025, "particles.support_factor": 6.0})
    sim = Simulation(scene, solver="pcisph")
    sim.run(0.01)  # raises Diverged on a failed health check
    # a checkpoint taken after the halving resumes with it: the same bits as the run going on
    save_checkpoint(tmp_path, sim, {"note": "test"})
    resumed = Simulation(scene, solver="pcisph")
    resumed.load_state_dict(load_checkpoint(tmp_path / "checkpoint.npz"))
    assert sim.solver.relaxation == resumed.solver.relaxation == 0.5
    assert sim.solver.calm_steps == resumed.solver.calm_steps > 0
    for run in (sim, resumed):
        run.run(0.02)
    assert np.array_equal(sim.state.fluid("x"), resumed.state.fluid("x"))
    assert sim.solver.relaxation == 0.5 and sim.solver.calm_steps < RECOVER_STEPS
    retries = sim.summary()["pcisph_retries"]
    while sim.solver.calm_steps > 0:  # to the step that doubles delta back
        sim.step()
    s = sim.summary()
    assert s["pcisph_relaxation"] == 1.0 and s["pcisph_retries"] == retries >= 1
    assert sim.solver.raised and sim.solver.recover_after == RECOVER_STEPS
    for _ in range(10):  # whole delta holds on the stirred column
        sim.step()
    s = sim.summary()
    assert s["pcisph_relaxation"] == 1.0 and s["pcisph_retries"] == retries
    assert s["pcisph_nonconverged_steps"] == 0 and s["density_error_step_max_avg_pct"] < 1.0


def test_warm_start_halves_the_compression_at_equal_iterations(small_dam, default_run):
    # the standing column (first 0.09 s): both need the minimum 3 iterations a step
    (cold, cold_its), _, _ = default_run
    assert cold["steps"] == STANDING_STEPS
    sim, its = iterations_per_step(with_pcisph(small_dam, warm_start=0.5), STANDING_STEPS)
    warm, warm_its = sim.summary(), np.mean(its)
    assert warm_its <= cold_its
    assert warm["density_error_avg_pct"] < 0.7 * cold["density_error_avg_pct"]  # measured 0.041 vs 0.081 %


def test_without_gravity_there_is_no_acoustic_cap():
    """c0 = 10 sqrt(2 g H) is 0 without gravity: the step is capped at dt_max alone (the
    cap once divided by c0 there), and the column, with nothing pulling it, stays put
    (the health check's plausible speed, 20 sqrt(2 g H), was 0 there and called the
    first step's 25 um/s a divergence)."""
    scene = load_scene("dam_break_2d", {"particles.radius": 0.02, "physics.gravity": [0.0, 0.0]})
    sim = Simulation(scene, solver="pcisph")
    assert sim.solver.c == 0 and sim.solver.dt_cap == scene.time.dt_max
    sim.run(0.02)
    assert sim.metrics.steps == pytest.approx(20, abs=1)  # at dt_max
    assert np.abs(sim.state.fluid("v")).max() < 1e-3  # m/s
