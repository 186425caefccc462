"""The scene library on disk: where the shipped scenes live, and which file a scene name
or path names."""

from __future__ import annotations

import stat
import tomllib
from pathlib import Path


def _scenes_dir() -> Path:
    """``$TAICHI_SPH_SCENES``, the checkout's scenes/, or the installed share/taichi_sph/scenes."""
    import os
    import sys

    candidates = [Path(os.environ["TAICHI_SPH_SCENES"])] if os.environ.get("TAICHI_SPH_SCENES") else []
    candidates += [Path(__file__).resolve().parent.parent / "scenes", Path(sys.prefix) / "share/taichi_sph/scenes"]
    return next((c for c in candidates if c.is_dir()), candidates[0])


SCENES_DIR = _scenes_dir()


def scene_path(name_or_path: str) -> Path:
    """A path as given, or the shipped scene of that name; a shipped name wins over a
    folder or other non-file of the same name in the working directory (a run folder)."""
    path = Path(name_or_path)
    shipped = SCENES_DIR / f"{name_or_path}.toml"
    if path.suffix == ".toml" or path.is_file() or (path.exists() and not shipped.is_file()):
        return path
    return shipped


def file_kind(path: Path) -> str | None:
    """What ``path`` is when it exists but is not a regular file (never opened: a FIFO would block)."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return None
    kinds = {stat.S_ISDIR: "a folder", stat.S_ISFIFO: "a FIFO", stat.S_ISSOCK: "a socket"}
    kinds.update({stat.S_ISCHR: "a device", stat.S_ISBLK: "a device"})
    return next((kind for test, kind in kinds.items() if test(mode)), None if stat.S_ISREG(mode) else "not a file")


def list_scenes() -> dict[str, str]:
    """Shipped scene names with their one-line descriptions."""
    out = {}
    for path in sorted(SCENES_DIR.glob("*.toml")):
        try:
            desc = tomllib.loads(path.read_text()).get("description", "")
        except (tomllib.TOMLDecodeError, OSError):
            desc = "(unreadable)"
        out[path.stem] = str(desc)
    return out
