"""2D dam break: conservation, a moving front, PCISPH's larger time step, and the
surge front against Martin & Moyce (1952)."""

import numpy as np
import pytest
from helpers import run_scene

from taichi_sph.bench.validation import GATE_SHIFT_T, front_error, load_reference

A = 0.5  # m, column width
G = 9.81


WCSPH_S = 0.1  # s simulated by the WCSPH run


@pytest.fixture(scope="module")
def wcsph_run():
    return run_scene("dam_break_2d", "wcsph", WCSPH_S)


PAST_IMPACT_S = 0.6  # the surge hits the far wall at ~0.45 s; Algorithm 1's order blew up at 0.53 s


@pytest.fixture(scope="module")
def pcisph_run():
    deepest = [0.0]  # m, deepest a fluid particle's centre got past a wall face, over every step
    early_dt = []  # s, the steps taken within the WCSPH run's window

    def track(sim):
        x = sim.state.fluid("x")
        deepest[0] = max(deepest[0], float(-x.min()), float((x - np.asarray(sim.scene.tank.size)).max()))
        if sim.t <= WCSPH_S * (1 + 1e-9):
            early_dt.append(sim.metrics.last.dt)

    sim = run_scene("dam_break_2d", "pcisph", PAST_IMPACT_S, on_step=track)
    sim.deepest_penetration = deepest[0]
    sim.early_dt_mean = float(np.mean(early_dt))
    return sim


def test_count_mass_and_finite(wcsph_run, pcisph_run):
    for sim in (wcsph_run, pcisph_run):
        assert sim.state.n_fluid == 5000
        m = sim.state.fluid("m")
        assert np.all(m == m[0])
        for name in ("x", "v", "rho", "p"):
            assert np.all(np.isfinite(sim.state.fluid(name)))


def test_front_moves_forward(wcsph_run, pcisph_run):
    for sim in (wcsph_run, pcisph_run):
        front = np.asarray(sim.metrics.front)
        assert front[0, 1] == pytest.approx(A - sim.scene.particles.radius, abs=1e-6)
        assert front[-1, 1] > front[0, 1] + 0.02
        assert np.all(np.diff(front[:, 1]) > -0.01)  # no big step back


def test_verlet_lists_change_rounding_only():
    """WCSPH keeps its neighbour lists (skin 0.2 of the support) until a particle has
    moved half the skin: the same 600 steps rebuilding every step end where they do, up
    to the rounding of a different summation order, which grows in the splash (measured
    after 600 steps: median 1e-6 m, max 5e-5 m; lists never rebuilt diverge by step 1164)."""
    fixed = {"time.dt": 8e-5}  # the same steps for both
    kept = run_scene("dam_break_2d", "wcsph", 600 * 8e-5, **fixed)
    every_step = run_scene("dam_break_2d", "wcsph", 600 * 8e-5, **fixed, **{"wcsph.neighbor_skin": 0.0})
    assert kept.solver.skin == pytest.approx(0.2) and every_step.solver.skin == 0
    assert kept.metrics.steps == every_step.metrics.steps == every_step.solver.rebuilds == 600
    assert kept.solver.rebuilds < kept.metrics.steps / 3  # the lists were kept most steps
    drift = np.linalg.norm(kept.state.fluid("x") - every_step.state.fluid("x"), axis=1)
    r = kept.scene.particles.radius
    assert np.median(drift) < 1e-3 * r and drift.max() < 0.05 * r, (np.median(drift), drift.max())


def test_pcisph_step_is_at_least_five_times_wcsph(wcsph_run, pcisph_run):
    """Over the same simulated time. PCISPH's step is min(cfl h / v_max, 2 h / c0) (the
    acoustic cap) and WCSPH's cfl h / (c0 + v_max), cfl = 0.4: their ratio is at least
    5 while v_max < c0 / 4 = 11 m/s, unless a PCISPH step is redone at half dt."""
    w = wcsph_run.summary()
    assert pcisph_run.early_dt_mean >= 5 * w["dt_mean"], (pcisph_run.early_dt_mean, w["dt_mean"])
    assert pcisph_run.summary()["dt_mean"] >= 4 * w["dt_mean"]  # the whole run, into the splash


def test_pcisph_density_error_within_tolerance(pcisph_run):
    s = pcisph_run.summary()
    tol = pcisph_run.scene.pcisph.tolerance
    assert s["density_error_avg_pct"] <= 2 * tol
    assert s["pcisph_iterations_avg"] >= pcisph_run.scene.pcisph.min_iterations
    assert s["pcisph_nonconverged_share"] < 0.1


def test_pcisph_survives_the_impact_on_the_far_wall(pcisph_run):
    """Through the corner impact the step ends on a checked prediction (final_check):
    at every step every particle stays in the tank, its centre at most a fifth of its
    radius past a wall face (the wall's first particle row lies a radius behind it;
    measured 0.5 mm = 0.1 r at the corner impact, t = 0.48 s), and no particle is
    squeezed far beyond the tolerance (before, one reached 57 % compression and the run
    diverged)."""
    assert pcisph_run.t >= PAST_IMPACT_S - 1e-9
    assert pcisph_run.deepest_penetration < 0.2 * pcisph_run.scene.particles.radius, pcisph_run.deepest_penetration
    assert pcisph_run.metrics.err_max < 0.3  # the largest single-particle compression of the run
    assert pcisph_run.metrics.err_max_sum / pcisph_run.metrics.steps < 0.02  # per-step max, averaged


def test_front_within_15_percent_of_experiment(pcisph_run):
    """Compared as published comparisons do, with the experiment moved earlier by the
    fixed gate delay dT = 0.175 (shared/data/README.md); the raw comparison, which
    carries that delay, is bounded by the data's spread plus the delay."""
    front = np.asarray(pcisph_run.metrics.front)
    ref = load_reference()
    shifted = front_error(front[:, 0], front[:, 1], A, G, ref, shift_T=GATE_SHIFT_T, window=(1.0, 2.5))
    raw = front_error(front[:, 0], front[:, 1], A, G, ref, window=(1.0, 2.5))
    assert shifted.points >= 2 and raw.points >= 2
    assert shifted.max < 0.15, shifted
    assert raw.rms < 0.20, raw
