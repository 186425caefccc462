"""The step run by a team of CPU workers (taichi_sph/team.py): the same run as one
member alone, and as the one-thread kernels (PCISPH within rounding: its error sums run
in halves)."""

import numpy as np
import pytest

from taichi_sph import threads
from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation

STEPS = 120
WCSPH_STEPS = 300


@pytest.fixture(scope="module")
def scene():
    # warm start, and a max_shift small enough that steps are redone at half dt
    return load_scene("dam_break_2d", {"particles.radius": 0.01, "pcisph.warm_start": 0.5, "pcisph.max_shift": 0.05})


def run_three_ways(scene, solver, steps):
    """(team, solo, one-thread kernels): positions after ``steps`` steps, metrics, the team."""
    mp = pytest.MonkeyPatch()
    # a team of two whatever the machine: with one worker, member 0 runs alone (the fallback)
    mp.setattr(threads, "pinned_workers", lambda: 2)
    out = {}
    for mode in ("team", "solo", "kernels"):
        sim = Simulation(scene, solver=solver)
        if mode == "kernels":
            sim.solver.team = None
        else:
            sim.solver.team.run_solo = mode == "solo"
        for _ in range(steps):
            sim.step()
        out[mode] = (sim.state.x.to_numpy(), sim.summary(), sim.solver.team)
    mp.undo()
    return out


@pytest.fixture(scope="module")
def runs(taichi_cpu, scene):
    return run_three_ways(scene, "pcisph", STEPS)


@pytest.fixture(scope="module")
def wcsph_runs(taichi_cpu):
    """WCSPH keeps its lists for several steps (its skin): both team kernels run."""
    scene = load_scene("dam_break_2d", {"particles.radius": 0.01})
    return run_three_ways(scene, "wcsph", WCSPH_STEPS)


def test_a_team_of_two_steps_as_one_member_alone(runs):
    x_team, s_team, team = runs["team"]
    x_solo, s_solo, solo_team = runs["solo"]
    assert team is not None and team.size == 2
    assert np.array_equal(x_team, x_solo)  # bit for bit: the same shares, summed in the same order
    for key in ("steps", "pcisph_iterations_avg", "pcisph_retries", "density_error_avg_pct"):
        assert s_team[key] == s_solo[key]
    assert s_team["pcisph_retries"] > 0  # the redo path ran
    assert solo_team.formed[None] == 0
    if threads.pinned_workers() >= 2:  # two workers, each on its own core
        assert team.formed[None] >= team.launches // 2  # the members met (a member late by 0.5 ms is left out)


def test_a_team_step_is_the_one_thread_step(runs):
    """The per-particle work is the same; only the error sums run in two halves, which can
    move the loop's decisions by rounding, not more."""
    x_team, s_team, _ = runs["team"]
    x_one, s_one, _ = runs["kernels"]
    assert s_team["steps"] == s_one["steps"]
    assert s_team["pcisph_iterations_avg"] == pytest.approx(s_one["pcisph_iterations_avg"], rel=0.01)
    assert np.abs(x_team - x_one).max() < 1e-4  # m; particles 1 cm apart


def test_checkpoints_do_not_carry_the_team(runs, scene):
    """A run checkpointed with a team resumes where there is none (one core), and back."""
    from taichi_sph.simulation import _walk

    sim = Simulation(scene, solver="pcisph")
    fields, scalars = _walk(sim)
    assert not [k for k in list(fields) + list(scalars) if ".team" in k]


def test_a_wcsph_team_step_is_the_one_thread_step(wcsph_runs):
    """Bit for bit as one member alone and as the one-thread kernels: no WCSPH sum feeds
    the run (2D; in 3D the team kernels, compiled without the CFG optimisation, may round
    differently)."""
    x_team, s_team, team = wcsph_runs["team"]
    assert team is not None and 1 < s_team["grid_rebuilds"] < WCSPH_STEPS  # lists rebuilt and kept
    for mode in ("solo", "kernels"):
        x, summary, _ = wcsph_runs[mode]
        assert np.array_equal(x_team, x), mode
        assert summary["grid_rebuilds"] == s_team["grid_rebuilds"]
    assert s_team["density_error_avg_pct"] == wcsph_runs["solo"][1]["density_error_avg_pct"]
