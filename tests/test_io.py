"""Frame files: npz with the documented keys, PLY and legacy VTK that ParaView opens."""

from types import SimpleNamespace

import numpy as np
import pytest

from taichi_sph.io import FrameWriter, load_frame, read_frames, write_json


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


def test_ply_header_and_payload(tmp_path):
    sim = SimpleNamespace(t=0.5, state=FakeState(7, 3))
    path = FrameWriter(tmp_path, "ply")(sim)
    raw = path.read_bytes()
    head, _, body = raw.partition(b"end_header\n")
    assert b"element vertex 7" in head and head.startswith(b"ply\nformat binary_little_endian 1.0")
    values = np.frombuffer(body, "<f4").reshape(7, -1)
    np.testing.assert_allclose(values[:, :3], sim.state.data["x"], rtol=1e-6)


def test_vtk_is_legacy_polydata(tmp_path):
    sim = SimpleNamespace(t=0.5, state=FakeState(5, 2))
    text = FrameWriter(tmp_path, "vtk")(sim).read_text()
    assert text.startswith("# vtk DataFile Version 3.0") and "POINTS 5 float" in text
    assert "SCALARS rho float 1" in text and "SCALARS p float 1" in text


def test_json_written_atomically(tmp_path):
    path = tmp_path / "summary.json"
    write_json(path, {"status": "ok", "x": float("nan")})
    write_json(path, {"status": "ok", "steps": 3})
    assert path.read_text().strip().endswith("}")
    assert not list(tmp_path.glob(".summary.json.*"))
