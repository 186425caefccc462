"""The perf bench's measurements on a small scene: both modes (a window of steps, a whole
run) give consistent rows; no timing is asserted (benchmarks are not tests)."""

import pytest

from taichi_sph.bench import peer, perf
from taichi_sph.memory import estimate
from taichi_sph.scene import load_scene


@pytest.fixture(scope="module")
def scene():
    return load_scene("still_water_2d")


@pytest.mark.parametrize("solver", ["wcsph", "pcisph"])
def test_window_row_is_consistent(scene, solver):
    row = perf.measure(scene, solver, steps=4, warmup=2)
    need = estimate(scene, solver)
    n = row["fluid_particles"]
    assert row["steps"] == 4 and (n, row["boundary_particles"]) == (need.n_fluid, need.n_boundary)
    assert row["particle_steps_per_s"] == pytest.approx(n * 4 / (row["ms_per_step"] * 4e-3))
    assert 0 < row["bytes_per_particle"] * (n + row["boundary_particles"]) <= need.field_bytes
    assert set(row["ms_per_pass_alone"]) == {
        "grid rebuild",
        "density",
        "non-pressure forces",
        "pressure (WCSPH: all; PCISPH: one iteration)",
    }
    # the window times the passes of the step a run takes, on every backend
    assert set(row["ms_per_step_by_phase"]) == {
        "between steps",
        "neighbours, density, forces",
        "pressure solve",
        "integrate",
    }
    if solver == "pcisph":
        assert row["pcisph_iterations_avg"] >= scene.pcisph.min_iterations
    assert 0 <= row["density_error_avg_pct"] < 1.0  # still water at rest
    perf.format_row({"case": "still", **row})


def test_whole_run_row_counts_every_step(scene):
    row = perf.measure_run(scene, "pcisph", sim_time=0.02)
    assert row["sim_time_s"] >= 0.02 - 1e-9
    assert row["wall_s_per_sim_s"] == pytest.approx(row["ms_per_step"] * 1e-3 / row["dt_mean"])
    assert row["density_error_step_max_pct"] >= row["density_error_avg_pct"] >= 0
    assert row["pcisph_nonconverged_steps"] == 0
    perf.format_row({"case": "still", **row})
    as_case = {**row, "case": "2d_5k"}  # printed beside both peers' numbers
    peer.add_peer_columns(as_case)
    assert "peer published" in perf.format_row(as_case) and "peer timed" in perf.format_row(as_case)


def test_peer_columns_give_both_ratios():
    """A row gets the peer's published numbers and the peer as timed, each with its
    ratios; a PCISPH row also gets the peer's DFSPH (its best solver) wall time."""
    row = {"case": "2d_5k", "solver": "pcisph", "particle_steps_per_s": 2.0e6, "wall_s_per_sim_s": 5.0}
    peer.add_peer_columns(row)
    for prefix, ratio, table in (("peer", "speedup", peer.PEER), ("peer_here", "speedup_here", peer.PEER_HERE)):
        wall, particle_steps = table[("2d_5k", "pcisph")]
        assert row[f"{ratio}_particle_steps"] == pytest.approx(2.0e6 / particle_steps)
        assert row[f"{ratio}_wall_per_sim_s"] == pytest.approx(wall / 5.0)
        assert row[f"{prefix}_dfsph_wall_s_per_sim_s"] == table[("2d_5k", "dfsph")][0]
    wcsph = {"case": "2d_5k", "solver": "wcsph", "particle_steps_per_s": 2.0e6, "wall_s_per_sim_s": 5.0}
    peer.add_peer_columns(wcsph)
    assert "peer_here_particle_steps_per_s" in wcsph and "peer_dfsph_wall_s_per_sim_s" not in wcsph


def test_front_error_where_the_run_covers_the_window():
    """A whole run long enough gets the validation bench's front error; one that stops
    before the window's end gets none. The front here is the reference itself: 0 %."""
    import math
    from types import SimpleNamespace

    from taichi_sph.bench.validation import load_reference

    scene = load_scene("dam_break_2d")
    a, g = 0.5, 9.81
    ref = load_reference()
    to_t = 1.0 / math.sqrt(2.0 * g / a)
    front = [[T * to_t, Z * a] for T, Z in ref]
    sim = SimpleNamespace(scene=scene, t=front[-1][0], metrics=SimpleNamespace(front=front))
    row = {}
    perf.add_front_error(row, sim)
    assert row["front_rms_pct"] == pytest.approx(0.0, abs=1e-9)
    assert row["front_rms_shifted_pct"] > 1.0  # the shifted comparison moves the reference
    short = SimpleNamespace(scene=scene, t=0.3, metrics=SimpleNamespace(front=front))
    row = {}
    perf.add_front_error(row, sim=short)
    assert row == {}


def test_peer_front_beside_ours():
    """The peer's front error of the same solver; a PCISPH row also its DFSPH's."""
    pcisph = {"case": "3d_21k", "solver": "pcisph"}
    peer.add_peer_front(pcisph)
    assert (pcisph["peer_front_rms_pct"], pcisph["peer_front_rms_shifted_pct"]) == peer.PEER_FRONT[("3d_21k", "pcisph")]
    assert pcisph["peer_dfsph_front_rms_pct"] == peer.PEER_FRONT[("3d_21k", "dfsph")][0]
    wcsph = {"case": "3d_21k", "solver": "wcsph"}
    peer.add_peer_front(wcsph)
    assert "peer_front_rms_pct" in wcsph and "peer_dfsph_front_rms_pct" not in wcsph
    none = {"case": "2d_20k", "solver": "pcisph"}
    peer.add_peer_front(none)
    assert none == {"case": "2d_20k", "solver": "pcisph"}


def test_whole_dam_break_run_reports_its_front():
    """A coarse dam break timed whole past the window's end (t = 0.48 s) reports its front
    error, and prints it beside the peer's."""
    coarse = load_scene("dam_break_2d", {"particles.radius": 0.025})
    row = perf.measure_run(coarse, "wcsph", sim_time=0.5)
    assert 0.0 < row["front_rms_pct"] < 25.0 and 0.0 < row["front_rms_shifted_pct"] < 25.0
    as_case = {**row, "case": "2d_5k", "status": "ok"}
    peer.add_peer_front(as_case)
    assert "front rms=" in perf.format_row(as_case) and "peer front" in perf.format_row(as_case)
