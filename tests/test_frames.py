"""ParaView output of a real run (format vtk): .vtp frames of the fluid state, walls.vtp
with every boundary particle once, and frames.pvd listing every frame with its time,
continued by a resumed run without duplicates or gaps. One small 2D simulation, reused."""

import dataclasses

import numpy as np
import pytest
from helpers import read_vtp
from test_io import pvd_entries

from taichi_sph import runner
from taichi_sph.checkpoint import CHECKPOINT, load_checkpoint
from taichi_sph.io import WALLS
from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation

SCENE = {"particles.radius": 0.02, "output.format": "vtk", "time.sim_time": 0.05}  # frames every 0.01 s


def on_the_frame_times(times) -> bool:
    """Times increasing, each the first step's at or past k frame_dt (steps are < 1 ms)."""
    late = np.asarray(times) - np.arange(len(times)) * 0.01
    return bool(np.all(np.diff(times) > 0) and np.all((late > -1e-9) & (late < 1e-3)))


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A run to 0.05 s whose only checkpoint is the first one (t = 0.02 s): on disk as a
    run killed at 0.05 s, with frames after its checkpoint."""
    out = tmp_path_factory.mktemp("frames")
    scene = load_scene("dam_break_2d", SCENE)
    sim = Simulation.from_scene(scene)
    saved = []
    real = runner.save_checkpoint

    def first_only(*args):
        if not saved:
            saved.append(real(*args))

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runner, "save_checkpoint", first_only)
        assert runner.HeadlessRun(sim, scene, out, "cpu", checkpoint_every=0.02, progress=False)() == 0
    return out, scene, sim


def test_frames_hold_the_fluid_state_and_the_pvd_lists_them(killed):
    out, _, sim = killed
    entries = pvd_entries(out)
    assert [f for _, f in entries] == [f"frames/frame_{k:06d}.vtp" for k in range(6)]
    for t, name in entries:
        assert read_vtp(out / name)["t"] == t
    assert on_the_frame_times([t for t, _ in entries])
    last = read_vtp(out / entries[-1][1])
    assert last["t"] == sim.t  # the run ended on its last frame
    n = sim.state.n_fluid
    assert last["points"].shape == (n, 3) and last["verts"].shape == (n,)
    np.testing.assert_array_equal(last["points"][:, :2], sim.state.fluid("x"))
    np.testing.assert_array_equal(last["points"][:, 2], 0.0)
    v = sim.state.fluid("v")
    np.testing.assert_array_equal(last["arrays"]["velocity"][:, :2], v)
    np.testing.assert_allclose(last["arrays"]["speed"], np.linalg.norm(v, axis=1), rtol=1e-6)
    np.testing.assert_array_equal(last["arrays"]["density"], sim.state.fluid("rho"))
    np.testing.assert_array_equal(last["arrays"]["pressure"], sim.state.fluid("p"))
    assert np.abs(v).max() > 0.1  # the column is falling: velocities are not trivially 0


def test_walls_hold_every_boundary_particle_once(killed):
    out, _, sim = killed
    walls = read_vtp(out / WALLS)
    assert walls["t"] is None and walls["arrays"] == {}
    x = sim.state.boundary("x")
    assert len(x) == sim.state.n_boundary > 0 and walls["verts"].shape == (len(x),)
    np.testing.assert_array_equal(walls["points"][:, :2], x)
    assert not [f for f in (out / "frames").iterdir() if "wall" in f.name]


def test_a_resumed_run_continues_the_pvd(killed):
    out, scene, sim = killed
    walls = (out / WALLS).stat()
    state = load_checkpoint(out / CHECKPOINT)
    sim.load_state_dict(state)  # the same simulation back at its checkpoint, as --resume does
    later = dataclasses.replace(scene, time=dataclasses.replace(scene.time, sim_time=0.07))
    run = runner.HeadlessRun(sim, later, out, "cpu", run=state["run"], progress=False)
    kept = state["run"]["frame_index"]
    assert 0 < kept < 6 and len(pvd_entries(out)) == kept  # the frames after the checkpoint went
    assert run() == 0
    entries = pvd_entries(out)
    assert [f for _, f in entries] == [f"frames/frame_{k:06d}.vtp" for k in range(8)]
    assert sorted(p.name for p in (out / "frames").iterdir()) == [f.split("/")[1] for _, f in entries]
    times = [t for t, _ in entries]
    assert on_the_frame_times(times) and times[-1] == sim.t
    assert [read_vtp(out / f)["t"] for _, f in entries] == times
    assert (out / WALLS).stat().st_ino == walls.st_ino  # written once, kept by the resume
