"""Checkpoints: one ``checkpoint.npz`` per run folder holding ``Simulation.state_dict()``
(every Taichi field as an array, plus a JSON record of clock, metrics, scene and the
run's own bookkeeping). Written atomically (temp file, fsync, rename), so a kill at any
moment leaves the previous checkpoint readable.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np

from . import __version__
from .io import atomic_write
from .particles import GHOST_X

CHECKPOINT = "checkpoint.npz"
FORMAT = 4  # 2: pcisph.warm_start a fraction, pcisph.step_retries; 3: pcisph.max_shift;
# 4: per-particle fields carry the ghost slot (particles.ParticleState), no grad_scale
_FIELD = "field:"


class CheckpointError(ValueError):
    """A missing, unreadable or incompatible checkpoint: one line, exit code 2."""


RUN_FILE = "run.json"  # the identity of the run a folder holds, written as it starts


def identity(name: str, scene_data: dict, solver: str, particles: int | None = None) -> dict:
    """What makes a run that run: its scene's name and content (the end time aside, which
    a resume may move), solver and particle count. Saved in the folder and its checkpoints."""
    content = {**scene_data, "time": {k: v for k, v in scene_data.get("time", {}).items() if k != "sim_time"}}
    digest = hashlib.sha256(json.dumps(content, sort_keys=True, allow_nan=True).encode()).hexdigest()[:16]
    out = {"scene": name, "scene_hash": digest, "solver": solver}
    if particles is not None:
        out["particles"] = particles
    return out


def folder_identity(folder: Path) -> dict | None:
    """The identity of the run in ``folder``: from run.json, else (older versions) the
    scene, solver and particle count of its summary.json; None if neither is readable."""
    for name in (RUN_FILE, "summary.json"):
        try:
            data = json.loads((Path(folder) / name).read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(data, dict):
            continue
        if name == RUN_FILE and isinstance(data.get("identity"), dict):
            return data["identity"]
        if name == "summary.json" and {"scene", "solver"} <= set(data):
            n = data.get("fluid_particles", 0) + data.get("boundary_particles", 0)
            return {"scene": data["scene"], "solver": data["solver"], **({"particles": n} if n else {})}
    return None


def check_identity(folder: Path, meta: dict) -> None:
    """Refuse a checkpoint whose run is not the folder's (one copied in from another run)."""
    saved = meta["run"].get("identity") or identity(meta["run"].get("scene_name"), meta["scene"], meta.get("solver"))
    here = folder_identity(folder)
    if here is None:
        return
    differ = [
        k for k in ("scene", "solver", "particles", "scene_hash") if k in saved and k in here and saved[k] != here[k]
    ]
    if differ:

        def show(d):
            return ", ".join(f"{d[k]:,} particles" if k == "particles" else f"{k} {d[k]}" for k in differ if k in d)

        raise CheckpointError(
            f"{Path(folder) / CHECKPOINT}: the checkpoint is of another run ({show(saved)}) than this folder's "
            f"({show(here)}); resume it from its own folder"
        )


def save_checkpoint(out_dir: Path, sim, run: dict) -> Path:
    """Write ``out_dir/checkpoint.npz``; ``run`` is the caller's bookkeeping (frame index...)."""
    d = sim.state_dict()
    meta = {k: v for k, v in d.items() if k != "fields"}
    meta.update(format=FORMAT, version=__version__, run=run)
    arrays = {_FIELD + name: a for name, a in d["fields"].items()}
    arrays["meta"] = np.array(json.dumps(meta, allow_nan=True))
    path = Path(out_dir) / CHECKPOINT
    atomic_write(path, lambda f: np.savez(f, **arrays))
    return path


def read_meta(path: Path) -> dict:
    """The JSON part of a checkpoint (scene, t, run bookkeeping), without the fields."""
    return _open(path)[0]


def load_checkpoint(path: Path) -> dict:
    """A ``state_dict`` (with ``fields``) plus ``run``; raises CheckpointError."""
    meta, fields = _open(path, with_fields=True)
    return {**meta, "fields": fields}


def _open(path: Path, with_fields: bool = False) -> tuple[dict, dict]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint (runs write one with --checkpoint-every or on Ctrl-C)")
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            fields = {k[len(_FIELD) :]: data[k] for k in data.files if k.startswith(_FIELD)} if with_fields else {}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, EOFError) as exc:
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc})") from None
    fmt = meta.get("format") if isinstance(meta, dict) else None
    if type(fmt) is not int or not 1 <= fmt <= FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {fmt!r}; formats 1 to {FORMAT} can be read")
    if not isinstance(meta.get("scene"), dict) or not isinstance(meta["scene"].get("pcisph", {}), dict):
        raise CheckpointError(f"{path}: unreadable checkpoint (no scene table)")
    if with_fields and meta["format"] < 4:
        fields = _add_ghost(fields)
    return _upgrade(meta), fields


def _add_ghost(fields: dict) -> dict:
    """Before format 4: per-particle fields end at the last particle, and PCISPH kept its
    kernel gradients per list slot. Append the ghost slot (far away, massless, at rest)
    and drop the gradients; the saved lists, not padded, hold as they are."""
    fields = {k: a for k, a in fields.items() if k != "solver.grad_scale"}
    n = len(fields["state.x"]) if "state.x" in fields else None
    for name, a in fields.items():
        if n and (name.startswith("state.") or name == "solver.x_pred") and len(a) == n:
            ghost = np.full_like(a[:1], GHOST_X if name in ("state.x", "solver.x_pred") else 0)
            if name == "state.id":
                ghost[:] = n
            fields[name] = np.concatenate([a, ghost])
    return fields


def _upgrade(meta: dict) -> dict:
    """Format 1: pcisph.warm_start was true (the whole last pressure) or false, and no
    step was redone; before 3 no step was redone for its particles' shift. The resumed
    run goes on as it would have."""
    p = meta["scene"].setdefault("pcisph", {})
    if meta["format"] == 1:
        if isinstance(p.get("warm_start"), bool):
            p["warm_start"] = 1.0 if p["warm_start"] else 0.0
        p.setdefault("step_retries", 0)
    if meta["format"] < 3:
        p.setdefault("max_shift", 0.0)
    meta["format"] = FORMAT
    return meta
