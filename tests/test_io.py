"""Frame files: npz with the documented keys, PLY, and VTK XML PolyData (.vtp) with its
.pvd time series, read back with VTK's own reader."""

import xml.etree.ElementTree as ET
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import read_vtp

from taichi_sph.io import COLLECTION, WALLS, FrameWriter, load_frame, read_frames, write_json


class FakeState:
    def __init__(self, n, dim):
        rng = np.random.default_rng(0)
        self.data = {"x": rng.random((n, dim)), "v": rng.random((n, dim)), "rho": rng.random(n), "p": rng.random(n)}

    def fluid(self, name):
        return self.data[name]


@pytest.mark.parametrize("dim", [2, 3])
def test_npz_frames_round_trip(tmp_path, dim):
    sim = SimpleNamespace(t=0.25, state=FakeState(10, dim))
    writer = FrameWriter(tmp_path, "npz")
    writer(sim)
    writer(sim)
    frames = read_frames(tmp_path)
    assert [f.name for f in frames] == ["frame_000000.npz", "frame_000001.npz"]
    data = load_frame(frames[0])
    assert set(data) == {"t", "x", "v", "rho", "p"}
    assert data["x"].shape == (10, dim) and data["x"].dtype == np.float32
    assert float(data["t"]) == 0.25


@pytest.mark.parametrize("dim", [2, 3])
def test_ply_header_and_payload(tmp_path, dim):
    sim = SimpleNamespace(t=0.5, state=FakeState(7, dim))
    path = FrameWriter(tmp_path, "ply")(sim)
    raw = path.read_bytes()
    head, _, body = raw.partition(b"end_header\n")
    assert b"element vertex 7" in head and head.startswith(b"ply\nformat binary_little_endian 1.0")
    props = [line.split()[-1] for line in head.decode().splitlines() if line.startswith("property")]
    assert props == ["x", "y", "z", "vx", "vy", "vz", "rho", "p"]
    values = np.frombuffer(body, "<f4").reshape(7, -1)
    data = sim.state.data
    np.testing.assert_allclose(values[:, :dim], data["x"], rtol=1e-6)
    np.testing.assert_allclose(values[:, 3 : 3 + dim], data["v"], rtol=1e-6)
    np.testing.assert_array_equal(values[:, dim:3], 0.0)  # 2D: z and vz are 0
    np.testing.assert_array_equal(values[:, 3 + dim : 6], 0.0)
    np.testing.assert_allclose(values[:, 6:], np.column_stack([data["rho"], data["p"]]), rtol=1e-6)


def pvd_entries(run_dir) -> list[tuple[float, str]]:
    """(timestep, file) of each data set in the run's frames.pvd."""
    root = ET.parse(run_dir / COLLECTION).getroot()
    assert root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


@pytest.mark.parametrize("dim", [2, 3])
def test_vtp_frames_read_back_with_vtk_and_list_in_the_pvd(tmp_path, dim):
    state = FakeState(6, dim)
    writer = FrameWriter(tmp_path, "vtk")
    times = [0.0, 0.125, 0.1 + 0.2]
    paths = [writer(SimpleNamespace(t=t, state=state)) for t in times]
    assert [p.name for p in paths] == [f"frame_{k:06d}.vtp" for k in range(3)]
    frame = read_vtp(paths[2])
    assert frame["t"] == 0.1 + 0.2  # the time as simulated, to the last bit
    assert set(frame["arrays"]) == {"velocity", "speed", "density", "pressure"}
    assert frame["points"].shape == frame["arrays"]["velocity"].shape == (6, 3)
    np.testing.assert_array_equal(frame["verts"], np.arange(6))  # one vertex cell per point
    data = state.data
    np.testing.assert_allclose(frame["points"][:, :dim], data["x"], rtol=1e-6)
    np.testing.assert_allclose(frame["arrays"]["velocity"][:, :dim], data["v"], rtol=1e-6)
    np.testing.assert_array_equal(frame["points"][:, dim:], 0.0)
    np.testing.assert_allclose(frame["arrays"]["speed"], np.linalg.norm(data["v"], axis=1), rtol=1e-6)
    np.testing.assert_allclose(frame["arrays"]["density"], data["rho"], rtol=1e-6)
    np.testing.assert_allclose(frame["arrays"]["pressure"], data["p"], rtol=1e-6)
    assert pvd_entries(tmp_path) == [(t, f"frames/{p.name}") for t, p in zip(times, paths)]


def test_pvd_lists_only_the_frames_a_resume_keeps(tmp_path):
    state = FakeState(3, 2)
    writer = FrameWriter(tmp_path, "vtk")
    for k in range(4):
        writer(SimpleNamespace(t=0.01 * k, state=state))
    resumed = FrameWriter(tmp_path, "vtk", start_index=2)
    assert resumed.remove_from(2) == 2
    assert pvd_entries(tmp_path) == [(0.0, "frames/frame_000000.vtp"), (0.01, "frames/frame_000001.vtp")]
    resumed(SimpleNamespace(t=0.02, state=state))
    assert [t for t, _ in pvd_entries(tmp_path)] == [0.0, 0.01, 0.02]
    FrameWriter(tmp_path, "npz").remove_from(0)  # a fresh run of another format in the folder
    assert not (tmp_path / COLLECTION).exists() and not list((tmp_path / "frames").iterdir())


def test_no_walls_file_without_wall_particles_or_for_other_formats(tmp_path):
    (tmp_path / WALLS).write_text("an earlier run's")
    planes = SimpleNamespace(state=SimpleNamespace(n_boundary=0))
    assert FrameWriter(tmp_path, "vtk").write_walls(planes) is None and not (tmp_path / WALLS).exists()
    (tmp_path / WALLS).write_text("an earlier run's")
    assert FrameWriter(tmp_path, "npz").write_walls(SimpleNamespace(state=FakeState(3, 2))) is None
    assert not (tmp_path / WALLS).exists()


def test_json_written_atomically(tmp_path):
    path = tmp_path / "summary.json"
    write_json(path, {"status": "ok", "x": float("nan")})
    write_json(path, {"status": "ok", "steps": 3})
    assert path.read_text().strip().endswith("}")
    assert not list(tmp_path.glob(".summary.json.*"))
