"""Run outputs: frames (.npz, or .ply / VTK XML .vtp with a .pvd time series for ParaView)
and summary.json.

Every file is written to a temporary name, flushed, fsynced and renamed, so a kill at
any moment leaves the previous version readable.
"""

from __future__ import annotations

import errno
import json
import os
import re
import tempfile
from pathlib import Path

import numpy as np

FRAME_KEYS = ("t", "x", "v", "rho", "p")


class OutputError(OSError):
    """A run's file could not be written; ``filename`` is the file meant, not its temp name."""

    @property
    def disk_full(self) -> bool:
        return self.errno in (errno.ENOSPC, errno.EDQUOT)


def atomic_write(path: Path, write) -> None:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it over.
    An OSError comes out as OutputError naming ``path``; the previous version stays."""
    path = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise


def write_json(path: Path, data: dict) -> None:
    text = json.dumps(data, indent=2, default=float, allow_nan=True) + "\n"
    atomic_write(path, lambda f: f.write(text.encode()))


def frame_arrays(sim) -> dict[str, np.ndarray]:
    s = sim.state
    return {
        "t": np.float64(sim.t),
        "x": s.fluid("x").astype(np.float32),
        "v": s.fluid("v").astype(np.float32),
        "rho": s.fluid("rho").astype(np.float32),
        "p": s.fluid("p").astype(np.float32),
    }


def _write_npz(f, data):
    np.savez_compressed(f, **data)


def _pad3(a: np.ndarray) -> np.ndarray:
    """(n, 2) or (n, 3) as (n, 3) float32; 2D gets z = 0."""
    out = np.zeros((len(a), 3), np.float32)
    out[:, : a.shape[1]] = a
    return out


def _write_ply(f, data):
    n = len(data["x"])
    props = ["x", "y", "z", "vx", "vy", "vz", "rho", "p"]
    head = ["ply", "format binary_little_endian 1.0", f"comment t = {float(data['t'])}", f"element vertex {n}"]
    head += [f"property float {p}" for p in props] + ["end_header", ""]
    f.write("\n".join(head).encode())
    f.write(np.column_stack([_pad3(data["x"]), _pad3(data["v"]), data["rho"], data["p"]]).astype("<f4").tobytes())


_VTK_TYPES = {"f": "Float32", "i": "Int64"}


def vtp_bytes(points: np.ndarray, point_data: dict[str, np.ndarray], t: float | None = None) -> bytes:
    """VTK XML PolyData: ``points`` (n, 2 or 3; 2D at z = 0) as one vertex cell each, so
    ParaView draws them, with ``point_data`` (name -> (n,) or (n, 2 or 3) array; vectors
    padded to 3D) and, given ``t``, the simulated time as the field array TimeValue.
    Binary: every array appended raw, little-endian, each after its UInt64 byte count."""
    n = len(points)
    blocks, offset = [], 0

    def array(a: np.ndarray, name: str | None = None) -> str:
        nonlocal offset
        kind = "i" if a.dtype.kind in "iu" else "f"
        a = np.ascontiguousarray(a, "<i8" if kind == "i" else "<f4")
        if kind == "f" and a.ndim == 2:
            a = _pad3(a)
        raw = a.tobytes()
        blocks.append(np.uint64(len(raw)).astype("<u8").tobytes() + raw)
        attrs = f' Name="{name}"' if name else ""
        attrs += ' NumberOfComponents="3"' if a.ndim == 2 else ""
        tag = f'<DataArray type="{_VTK_TYPES[kind]}"{attrs} format="appended" offset="{offset}"/>'
        offset += len(blocks[-1])
        return tag

    vectors = [k for k, a in point_data.items() if a.ndim == 2]
    head = ['<?xml version="1.0"?>']
    head.append('<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">')
    head.append("<PolyData>")
    if t is not None:
        head.append(
            '<FieldData><DataArray type="Float64" Name="TimeValue" NumberOfTuples="1" format="ascii">'
            f"{float(t)!r}</DataArray></FieldData>"
        )
    head.append(
        f'<Piece NumberOfPoints="{n}" NumberOfVerts="{n}" NumberOfLines="0" NumberOfStrips="0" NumberOfPolys="0">'
    )
    head.append(f'<PointData Vectors="{vectors[0]}">' if vectors else "<PointData>")
    head += [array(a, name) for name, a in point_data.items()]
    head.append("</PointData>")
    head += ["<Points>", array(np.asarray(points)), "</Points>"]
    ids = np.arange(n, dtype=np.int64)
    head += ["<Verts>", array(ids, "connectivity"), array(ids + 1, "offsets"), "</Verts>"]
    head += ["</Piece>", "</PolyData>", '<AppendedData encoding="raw">', "_"]
    tail = b"\n</AppendedData>\n</VTKFile>\n"
    return "\n".join(head).encode() + b"".join(blocks) + tail


def _write_vtp(f, data):
    v = data["v"]
    point_data = {"velocity": v, "speed": np.linalg.norm(v, axis=1), "density": data["rho"], "pressure": data["p"]}
    f.write(vtp_bytes(data["x"], point_data, data["t"]))


WRITERS = {"npz": _write_npz, "ply": _write_ply, "vtk": _write_vtp}
EXTENSIONS = {"npz": "npz", "ply": "ply", "vtk": "vtp"}  # format -> frame file suffix
COLLECTION = "frames.pvd"  # format vtk: the frames as one time series, for ParaView
WALLS = "walls.vtp"  # format vtk: every boundary particle, once per run folder


def _frame_number(name: str) -> int | None:
    stem = name.split(".")[0]
    return int(stem[6:]) if stem.startswith("frame_") and stem[6:].isdigit() else None


def vtp_time(path: Path) -> float | None:
    """The TimeValue in the head of a .vtp frame, or None if it has none."""
    with open(path, "rb") as f:
        head = f.read(2048)
    m = re.search(rb'Name="TimeValue"[^>]*>([^<]+)<', head)
    return float(m.group(1)) if m else None


class FrameWriter:
    """Writes ``frames/frame_NNNNNN.<ext>`` (npz frames carry t, x, v, rho, p). Format
    vtk also keeps ``frames.pvd`` beside ``frames/``: every frame on disk with its
    simulated time, rewritten (atomically) after each frame, so it stays readable."""

    def __init__(self, out_dir: Path, fmt: str = "npz", start_index: int = 0):
        self.out = Path(out_dir)
        self.dir = self.out / "frames"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.fmt = fmt
        self.index = start_index
        self.last: dict[str, np.ndarray] | None = None  # arrays of the last frame written
        self.last_path: Path | None = None
        self.series: list[tuple[float, str]] = []  # format vtk: (t, file) of each frame in frames.pvd

    def __call__(self, sim) -> Path:
        path = self.dir / f"frame_{self.index:06d}.{EXTENSIONS[self.fmt]}"
        data = frame_arrays(sim)
        atomic_write(path, lambda f: WRITERS[self.fmt](f, data))
        self.index += 1
        self.last, self.last_path = data, path
        if self.fmt == "vtk":
            self.series.append((float(data["t"]), f"frames/{path.name}"))
            self.write_collection()
        return path

    def remove_from(self, index: int) -> int:
        """Delete frames numbered ``index`` and above and stray temp files (before a
        resume recomputes them), and list the frames kept in frames.pvd (format vtk; an
        older frames.pvd goes otherwise); return how many files went."""
        gone = 0
        for p in self.dir.glob("*"):
            number = _frame_number(p.name)
            stale = p.name.startswith(".") and p.name.endswith(".tmp")
            stale |= number is not None and number >= index
            if stale and p.is_file():
                p.unlink()
                gone += 1
        self.series = []
        if self.fmt == "vtk":
            for p in sorted(self.dir.glob("frame_*.vtp")):
                t = vtp_time(p)
                if t is not None and _frame_number(p.name) is not None:
                    self.series.append((t, f"frames/{p.name}"))
        self.write_collection()
        return gone

    def write_collection(self) -> None:
        """``frames.pvd``: a ParaView time series of the frames in ``series``; none without any."""
        path = self.out / COLLECTION
        if not self.series:
            path.unlink(missing_ok=True)
            return
        rows = [f'    <DataSet timestep="{t!r}" group="" part="0" file="{name}"/>' for t, name in self.series]
        text = "\n".join(
            [
                '<?xml version="1.0"?>',
                '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
                "  <Collection>",
                *rows,
                "  </Collection>",
                "</VTKFile>",
                "",
            ]
        )
        atomic_write(path, lambda f: f.write(text.encode()))

    def write_walls(self, sim) -> Path | None:
        """``walls.vtp`` (format vtk): every boundary particle, the tank's walls and any
        other. They never move, so it is written once per run folder: a resumed run keeps
        the one there. None, and no file, for other formats or walls without particles."""
        path = self.out / WALLS
        if self.fmt != "vtk" or not sim.state.n_boundary:
            path.unlink(missing_ok=True)
            return None
        if not (self.index and path.exists()):
            atomic_write(path, lambda f: f.write(vtp_bytes(sim.state.boundary("x"), {})))
        return path


def read_frames(run_dir: Path) -> list[Path]:
    """The npz frames of a run, in order."""
    return sorted((Path(run_dir) / "frames").glob("frame_*.npz"))


def load_frame(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}
