"""Resource guard: particle counts, field memory and frame disk space estimated from a
scene before any array or Taichi field exists. No Taichi import.

The counts follow the lattices of ``particles.fluid_positions`` (spacing 2r, one point
per cell of each block, less the points near obstacles; overlapping blocks are counted
twice, an upper bound) and of ``boundary.ParticleWalls`` (``layers`` rows behind every
inner face, and the obstacles' shells), counted by ``obstacles``' functions; bytes per particle
follow the fields of ``ParticleState``, ``Solver``/``PCISPH`` and ``HashGrid`` (its
neighbour lists dominate). Tests check counts and bytes against a real Simulation, so a
new field shows up as a failing test rather than a silent underestimate.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from .grid_layout import box_cells, cell_size, list_slots, table_size
from .obstacles import fluid_left, shell_count

INT = 4  # bytes of an i32 field entry
# Fields are multiplied by this: Taichi's runtime and allocator rounding, to_numpy copies
# made for frames and checkpoints, and per-particle fields added later (e.g. a sort buffer).
HEADROOM = 1.5
I32_LIMIT = 2**31  # elements a Taichi field can index (i32)
GiB = 1024**3


class ResourceError(ValueError):
    """The run would not fit: reported in one line, exit code 2."""


@dataclass(frozen=True)
class Estimate:
    n_fluid: int
    n_boundary: int
    field_bytes: int  # Taichi fields (host on the CPU backend, device memory on a GPU)
    staging_bytes: int  # numpy arrays on the host while the particles are laid out
    frame_bytes: int  # one frame file, upper bound
    list_entries: int = 0  # entries of the neighbour-list field, the largest Taichi field
    table_slots: int = 0  # slots of the grid's hash table

    @property
    def n(self) -> int:
        return self.n_fluid + self.n_boundary


def _axis_count(length: float, spacing: float) -> int:
    return max(1, round(length / spacing))


def fluid_count(scene) -> int:
    """Lattice points of all blocks, as ``fluid_positions`` lays them out, less those
    obstacles remove (overlapping blocks counted twice). Refuses a count beyond what a
    Taichi field can index before laying out a block's axes (at r = 1e-10 m their
    coordinates alone would take gigabytes)."""
    spacing = 2.0 * scene.particles.radius
    bound = sum(math.prod(int((hi - lo) / spacing) + 1 for lo, hi in zip(b.min, b.max)) for b in scene.blocks)
    if bound >= I32_LIMIT:
        raise ResourceError(
            f"scene {scene.name}: about {bound:.3g} fluid particles, more than the {I32_LIMIT:,} a Taichi field "
            "can index; use a larger particles.radius"
        )
    return sum(fluid_left(scene, b)[1] for b in scene.blocks)


def boundary_count(scene) -> int:
    """Particles of the closed wall box: the grid with ``layers`` extra rows each side
    minus its inside, plus the obstacles' shells; plane walls have none."""
    if scene.tank.boundary != "particles":
        return 0
    d = 2.0 * scene.particles.radius
    inner = [_axis_count(length, d) for length in scene.tank.size]
    layers = scene.tank.layers
    walls = math.prod(n + 2 * layers for n in inner) - math.prod(inner)
    return walls + sum(shell_count(o, scene) for o in scene.obstacles)


def estimate(scene, solver: str | None = None, f64: bool = False) -> Estimate:
    """Bytes the run's fields need, from particle counts only."""
    fp = 8 if f64 else 4
    dim = scene.dim
    n_fluid, n_boundary = fluid_count(scene), boundary_count(scene)
    n = max(n_fluid + n_boundary, 1)
    per_particle = (
        4 * dim + 4
    ) * fp + 3 * INT  # state: x v a + reorder scratch, rho p m + scratch; n_neighbors id + scratch
    per_particle += dim * fp  # solver: a_p
    if (solver or scene.solver) == "pcisph":
        per_particle += (dim + 2) * fp  # x_pred, rho_pred, p_applied
    # grid: cell (shared slots), slot, rank, sorted_id, n_neighbors, flags, order, near_static
    per_particle += (dim + 8) * INT
    per_particle += dim * fp  # grid: sorted_x
    skin = scene.wcsph.neighbor_skin if (solver or scene.solver) == "wcsph" else 0.0
    if skin > 0:
        per_particle += dim * fp  # grid: x_built
    slots = list_slots(dim, scene.particles.support_factor * (1.0 + skin) / 2.0)
    per_particle += slots * INT  # grid: neighbour lists (the fill's scratch slot included)
    support = scene.particles.support_factor * scene.particles.radius
    cells = box_cells(scene.tank.size, cell_size((1.0 + skin) * support, dim, linear=True))
    table = table_size(n, math.prod(cells))
    grid_table = 2 * (table + 1) * INT + (table // 1024) * INT  # count, start, block_sum
    grid_table += (n // 1024 + 3) * INT  # flag_block_sum, flag_start's extra entry, n_moving
    fields = (n + 1) * per_particle + grid_table  # (+ 1: the state's ghost slot)
    staging = n * dim * 8 * 4  # float64 lattice, meshgrid, unique keys, concatenation
    # float32 x v rho p, uncompressed (npz); ply: x v in 3D; vtp: also speed, and a vertex cell (2 x int64)
    per_frame = {"npz": (2 * dim + 2) * 4, "ply": 8 * 4, "vtk": 9 * 4 + 16}[scene.output.format]
    frame = n_fluid * per_frame + 2048  # + the file's header
    return Estimate(n_fluid, n_boundary, int(fields), int(staging), int(frame), (n + 1) * slots, table)


def available_host_bytes() -> int | None:
    """MemAvailable from /proc/meminfo, else free physical pages; None if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def nvidia_smi(query: str) -> str | None:
    """First line of ``nvidia-smi --query-gpu=QUERY``, or None without a readable answer."""
    if not shutil.which("nvidia-smi"):
        return None
    try:
        out = subprocess.run(
            ["nvidia-smi", f"--query-gpu={query}", "--format=csv,noheader,nounits"],
            capture_output=True,
            text=True,
            check=False,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    lines = out.stdout.strip().splitlines()
    return lines[0].strip() if out.returncode == 0 and lines else None


def available_device_bytes(arch: str) -> int | None:
    """Free memory of the first CUDA device by ``nvidia-smi``; None if not a CUDA run or unknown."""
    free_mib = nvidia_smi("memory.free") if arch == "cuda" else None
    try:
        return int(free_mib) * 1024**2 if free_mib else None
    except ValueError:
        return None


def _gib(b: float) -> str:
    return f"{b / GiB:.3g} GiB"


def check_resources(
    scene,
    solver: str | None = None,
    f64: bool = False,
    arch: str = "cpu",
    max_particles: int | None = None,
    out_dir: Path | None = None,
    host_bytes: int | None = None,
    device_bytes: int | None = None,
    checkpoints: bool = False,
    disk_bytes: int | None = None,
) -> Estimate:
    """Raise ResourceError when the scene exceeds ``max_particles``, what a Taichi field
    can index, the free host or device memory, or the free disk space its frames (and
    with ``checkpoints`` its checkpoint) need; return the estimate."""
    e = estimate(scene, solver, f64)
    counts = f"{e.n:,} particles ({e.n_fluid:,} fluid + {e.n_boundary:,} boundary)"
    hint = "use a larger particles.radius or a smaller tank"
    if max_particles is not None and e.n > max_particles:
        raise ResourceError(f"scene {scene.name}: {counts} exceed --max-particles {max_particles:,}; {hint}")
    need_fields = HEADROOM * e.field_bytes
    host = available_host_bytes() if host_bytes is None else host_bytes
    device = available_device_bytes(arch) if device_bytes is None else device_bytes
    on_host = e.staging_bytes + (need_fields if arch == "cpu" else 0)
    if host is not None and on_host > host:
        raise ResourceError(
            f"scene {scene.name}: {counts} need about {_gib(on_host)} of host memory, {_gib(host)} available; {hint}"
        )
    if device is not None and arch != "cpu" and need_fields > device:
        raise ResourceError(
            f"scene {scene.name}: {counts} need about {_gib(need_fields)} of {arch} device memory, "
            f"{_gib(device)} free; {hint}"
        )
    # Taichi indexes a field's elements with i32: a larger field does not compile or wraps around
    if e.list_entries >= I32_LIMIT:
        raise ResourceError(
            f"scene {scene.name}: {counts} need {e.list_entries:,} neighbour-list entries, more than the "
            f"{I32_LIMIT:,} a Taichi field can index (at most {I32_LIMIT // (e.list_entries // (e.n + 1)):,} "
            f"particles); {hint}"
        )
    if e.table_slots >= I32_LIMIT:
        raise ResourceError(
            f"scene {scene.name}: the grid's table of {e.table_slots:,} slots exceeds {I32_LIMIT:,}; {hint}"
        )
    if out_dir is not None:
        frames = int(scene.time.sim_time / scene.time.frame_dt) + 1
        need_disk = frames * e.frame_bytes
        if scene.output.format == "vtk":
            need_disk += e.n_boundary * (3 * 4 + 16) + 1024  # walls.vtp, written once
        what = f"{frames:,} frames"
        if checkpoints:  # every field, uncompressed; the new one is written beside the old
            need_disk += 2 * e.field_bytes
            what += " and the checkpoint"
        probe = Path(out_dir)
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        free = shutil.disk_usage(probe).free if disk_bytes is None else disk_bytes
        if need_disk > free:
            raise ResourceError(
                f"--out {out_dir}: {what} need about {_gib(need_disk)} of disk, {_gib(free)} free "
                f"under {probe}; raise time.frame_dt or shorten time.sim_time"
            )
    return e
