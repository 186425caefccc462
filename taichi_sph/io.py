"""Run outputs: frames (.npz, or .ply / legacy .vtk for ParaView) and summary.json.

Every file is written to a temporary name, flushed, fsynced and renamed, so a kill at
any moment leaves the previous version readable.
"""

from __future__ import annotations

import errno
import json
import os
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


def _write_ply(f, data):
    x, v = data["x"], data["v"]
    n, dim = x.shape
    xyz = np.zeros((n, 3), np.float32)
    xyz[:, :dim] = x
    props = ["x", "y", "z"] + [f"v{c}" for c in "xyz"[:dim]] + ["rho", "p"]
    head = ["ply", "format binary_little_endian 1.0", f"comment t = {float(data['t'])}", f"element vertex {n}"]
    head += [f"property float {p}" for p in props] + ["end_header", ""]
    f.write("\n".join(head).encode())
    f.write(np.column_stack([xyz, v, data["rho"], data["p"]]).astype("<f4").tobytes())


def _write_vtk(f, data):
    x = data["x"]
    n, dim = x.shape
    xyz = np.zeros((n, 3), np.float32)
    xyz[:, :dim] = x
    out = [f"# vtk DataFile Version 3.0\ntaichi_sph t = {float(data['t'])}\nASCII\nDATASET POLYDATA\n"]
    out.append(f"POINTS {n} float\n" + "\n".join(" ".join(f"{c:.7g}" for c in row) for row in xyz) + "\n")
    out.append(f"VERTICES {n} {2 * n}\n" + "\n".join(f"1 {i}" for i in range(n)) + "\n")
    out.append(f"POINT_DATA {n}\n")
    for name in ("rho", "p"):
        out.append(f"SCALARS {name} float 1\nLOOKUP_TABLE default\n" + "\n".join(f"{c:.7g}" for c in data[name]) + "\n")
    f.write("".join(out).encode())


WRITERS = {"npz": _write_npz, "ply": _write_ply, "vtk": _write_vtk}


class FrameWriter:
    """Writes ``frames/frame_NNNNNN.<fmt>``; npz frames carry t, x, v, rho, p."""

    def __init__(self, out_dir: Path, fmt: str = "npz", start_index: int = 0):
        self.dir = Path(out_dir) / "frames"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.fmt = fmt
        self.index = start_index
        self.last: dict[str, np.ndarray] | None = None  # arrays of the last frame written
        self.last_path: Path | None = None

    def __call__(self, sim) -> Path:
        path = self.dir / f"frame_{self.index:06d}.{self.fmt}"
        data = frame_arrays(sim)
        atomic_write(path, lambda f: WRITERS[self.fmt](f, data))
        self.index += 1
        self.last, self.last_path = data, path
        return path

    def remove_from(self, index: int) -> int:
        """Delete frames numbered ``index`` and above and stray temp files (before a
        resume recomputes them); return how many files went."""
        gone = 0
        for p in self.dir.glob("*"):
            stem = p.name.split(".")[0]
            stale = p.name.startswith(".") and p.name.endswith(".tmp")
            stale |= stem.startswith("frame_") and stem[6:].isdigit() and int(stem[6:]) >= index
            if stale and p.is_file():
                p.unlink()
                gone += 1
        return gone


def read_frames(run_dir: Path) -> list[Path]:
    """The npz frames of a run, in order."""
    return sorted((Path(run_dir) / "frames").glob("frame_*.npz"))


def load_frame(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}
