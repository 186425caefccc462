"""The perf bench's measurements on a small scene: both modes (a window of steps, a whole
run) give consistent rows; no timing is asserted (benchmarks are not tests)."""

import pytest

from taichi_sph import perf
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
