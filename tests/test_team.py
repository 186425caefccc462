"""The step run by a team of CPU workers (taichi_sph/team.py): the same run as one
member alone, and as the one-thread kernels (PCISPH within rounding: its error sums run
in halves); launched from kept contexts (taichi_sph/launch.py), the same run as through
Taichi's ordinary call."""

from dataclasses import dataclass

import numpy as np
import pytest

from taichi_sph import threads
from taichi_sph.launch import PreparedLaunch
from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation
from taichi_sph.solver import Solver
from taichi_sph.team import JoinPolicy

STEPS = 120
WCSPH_STEPS = 300


@pytest.fixture(scope="module")
def scene():
    # warm start, and a max_shift small enough that steps are redone at half dt
    return load_scene("dam_break_2d", {"particles.radius": 0.01, "pcisph.warm_start": 0.5, "pcisph.max_shift": 0.05})


MODES = ("team", "solo", "alone", "ordinary", "kernels")


@dataclass
class Run:
    """What one mode's run left: positions, summary, and its team's counts (this run's)."""

    x: np.ndarray
    summary: dict
    solver: str
    team_size: int | None
    launches: int
    formed: int
    alone_launches: int
    prepared: dict  # the team step's variants this run launched (alone or not): PreparedLaunch or None


class Ways(dict):
    """mode -> Run; ``sim``: the one simulation every mode ran."""


def run_ways(scene, solver, steps):
    """By mode, ``steps`` steps from the same start. team: as the machine lets it (formed,
    member 0 solo, or alone after misses); solo: member 0 runs every share in the pool's
    launch; alone: on the launching thread (every launch); ordinary: the team through
    Taichi's ordinary call; kernels: the one-thread kernels. One simulation runs them all,
    restored to its start before each (``load_state_dict``, bit for bit: test_robustness),
    so its kernels compile once, not once per mode (a simulation's compiling is most of
    its cost in these tests: ~10 s of a tiny one's on the 2-core CI machine)."""
    mp = pytest.MonkeyPatch()
    # a team of two whatever the machine: with one worker, member 0 runs alone (the fallback)
    mp.setattr(threads, "pinned_workers", lambda: 2)
    sim = Simulation(scene, solver=solver)
    start, sv = sim.state_dict(), sim.solver
    team = sv.team
    policy = team.policy  # (the process's, which the alone mode sets aside)
    ways = Ways()
    for mode in MODES:
        sim.load_state_dict(start)
        mp.setattr(Solver, "prepared_launches", mode != "ordinary")
        sv._team_launches = {}  # (ordinary: none to use; the others prepare theirs again)
        team.run_solo = mode == "solo"
        if mode == "alone":
            team.policy = JoinPolicy()
            team.policy.alone_left = 10**9
        if mode == "kernels":
            sv.team = None
        before = team.launches, team.formed[None], team.alone_launches
        for _ in range(steps):
            sim.step()
        counts = [now - b for now, b in zip((team.launches, team.formed[None], team.alone_launches), before)]
        size = sv.team.size if sv.team is not None else None
        x = sim.state.x.to_numpy()
        ways[mode] = Run(x, sim.summary(), sv.name, size, *counts, prepared=dict(sv._team_launches))
        team.policy, team.run_solo, sv.team = policy, False, team
    mp.undo()
    ways.sim = sim
    return ways


@pytest.fixture(scope="module")
def runs(taichi_cpu, scene):
    return run_ways(scene, "pcisph", STEPS)


@pytest.fixture(scope="module")
def wcsph_runs(taichi_cpu):
    """WCSPH keeps its lists for several steps (its skin): the team kernel both rebuilds and keeps them."""
    scene = load_scene("dam_break_2d", {"particles.radius": 0.01})
    return run_ways(scene, "wcsph", WCSPH_STEPS)


@pytest.mark.parametrize("mode", ["solo", "alone"])
def test_a_team_of_two_steps_as_one_member_alone(runs, mode):
    team, one = runs["team"], runs[mode]
    assert team.team_size == 2 and team.launches == STEPS
    assert np.array_equal(team.x, one.x)  # bit for bit: the same shares, summed in the same order
    for key in ("steps", "pcisph_iterations_avg", "pcisph_retries", "density_error_avg_pct"):
        assert team.summary[key] == one.summary[key]
    assert team.summary["pcisph_retries"] > 0  # the redo path ran
    assert one.formed == 0
    assert (one.alone_launches == one.launches) == (mode == "alone")


def test_most_launches_do_not_wait_in_vain(runs):
    """Member 0 waits up to 0.5 ms for the others to join. Where they come (two workers
    on cores that wake fast) the team forms; where they do not (a 2-core microVM whose
    idle core wakes in milliseconds), the launches after a few misses run alone: either
    way at most half of the launches waited for a team that did not form."""
    team = runs["team"]
    if threads.pinned_workers() >= 2:  # two workers, each on its own core
        assert team.formed + team.alone_launches >= team.launches // 2
    else:  # one worker: nobody joins; after the first misses, the launches run alone
        assert team.formed == 0 and team.alone_launches >= team.launches // 2


def test_after_misses_the_launches_run_alone_and_the_team_is_retried():
    """JoinPolicy: 8 misses in a row, then 8 launches alone, then one try; each missed
    try doubles the pause (at most 1024); a formed team resets it."""
    from taichi_sph.team import ALONE_MAX, MISSES_BEFORE_ALONE

    policy = JoinPolicy()

    def launches(formed: bool, n: int) -> str:
        out = ""
        for _ in range(n):
            if policy.next_alone():
                out += "a"
            else:
                policy.joined_or_not(formed)
                out += "t"
        return out

    m = MISSES_BEFORE_ALONE
    assert launches(False, m + m + 1 + 2 * m + 1) == "t" * m + "a" * m + "t" + "a" * 2 * m + "t"
    assert launches(False, 4 * m) == "a" * 4 * m  # the pause after that try
    assert launches(True, 1) == "t"  # the team formed: back to trying every launch
    assert launches(False, m - 1) == "t" * (m - 1)
    policy.alone_next = ALONE_MAX
    launches(False, 1)
    assert policy.alone_left == ALONE_MAX and policy.alone_next == ALONE_MAX


def test_forced_solo_launches_are_not_misses(taichi_cpu):
    """A forced solo run (run_solo, the tests' way to run member 0 alone) says nothing of
    how the machine's cores wake: it leaves the process's policy as it was."""
    from taichi_sph.team import Team

    team = Team(2)
    team.policy, team.run_solo = JoinPolicy(), True
    for _ in range(50):
        assert not team.next_alone()
        team.joined_or_not(False)
    assert team.policy.misses == 0 and team.policy.alone_left == 0


def test_a_team_step_is_the_one_thread_step(runs):
    """The per-particle work is the same; only the error sums run in two halves, which can
    move the loop's decisions by rounding, not more."""
    team, one = runs["team"], runs["kernels"]
    assert one.team_size is None and one.launches == 0
    assert team.summary["steps"] == one.summary["steps"]
    assert team.summary["pcisph_iterations_avg"] == pytest.approx(one.summary["pcisph_iterations_avg"], rel=0.01)
    assert np.abs(team.x - one.x).max() < 1e-4  # m; particles 1 cm apart


def test_checkpoints_do_not_carry_the_team(runs):
    """A run checkpointed with a team resumes where there is none (one core), and back."""
    from taichi_sph.simulation import _walk

    assert runs.sim.solver.team is not None
    fields, scalars = _walk(runs.sim)
    assert not [k for k in list(fields) + list(scalars) if ".team" in k]


def test_a_wcsph_team_step_is_the_one_thread_step(wcsph_runs):
    """Bit for bit as one member alone and as the one-thread kernels: no WCSPH sum feeds
    the run (2D; in 3D the team kernels, compiled without the CFG optimisation, may round
    differently)."""
    team = wcsph_runs["team"]
    assert team.team_size == 2 and 1 < team.summary["grid_rebuilds"] < WCSPH_STEPS  # lists rebuilt and kept
    for mode in ("solo", "alone", "kernels"):
        run = wcsph_runs[mode]
        assert np.array_equal(team.x, run.x), mode
        assert run.summary["grid_rebuilds"] == team.summary["grid_rebuilds"]
    assert team.summary["density_error_avg_pct"] == wcsph_runs["solo"].summary["density_error_avg_pct"]


@pytest.mark.parametrize("which", ["runs", "wcsph_runs"])
def test_a_prepared_launch_is_the_ordinary_call(which, request):
    """The team step launched from kept contexts after its first call (the lists rebuilt
    and, for WCSPH, kept: one kernel) gives the run of Taichi's ordinary call bit for bit."""
    out = request.getfixturevalue(which)
    team, ordinary = out["team"], out["ordinary"]
    assert team.prepared and all(isinstance(p, PreparedLaunch) for p in team.prepared.values())
    assert not ordinary.prepared  # (never prepared)
    assert np.array_equal(team.x, ordinary.x)
    for key in ("steps", "sim_time", "density_error_avg_pct", "grid_rebuilds"):
        assert team.summary[key] == ordinary.summary[key]


def test_a_kernel_with_a_return_value_is_not_prepared(taichi_cpu):
    """launch.prepare takes kernels that return nothing (their results are read back
    through an array); others keep Taichi's ordinary call."""
    import taichi as ti

    from taichi_sph.launch import prepare
    from taichi_sph.odop import data_oriented

    @data_oriented
    class Owner:
        @ti.kernel
        def twice(self, a: float) -> float:
            return 2.0 * a

        @ti.kernel
        def into(self, a: float, out: ti.types.ndarray()):
            out[0] = 2.0 * a

    owner, out = Owner(), np.zeros(1)
    assert owner.twice(1.5) == 3.0
    assert prepare(Owner.twice, owner, (1.5,)) is None
    owner.into(1.5, out)
    launch = prepare(Owner.into, owner, (1.5, out))
    launch(4.0, out)
    assert out[0] == 8.0
