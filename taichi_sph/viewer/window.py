"""The GGUI viewer: a live simulation (``run_window``), one offscreen frame
(``screenshot``) and the replay of a finished run (``python -m taichi_sph view RUN_DIR``).

Imported only when a window or a screenshot is wanted; headless runs never load it.
Taichi 1.7's GGUI reports letters, space, Tab, Escape, arrows and mouse buttons but not
digits or punctuation, so every control has a letter key (and a panel button).
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
import types

from .camera import FreeCamera
from .colors import QUANTITIES
from .session import LiveSession, ReplaySession, RunError, load_run, read_frame

EXIT_OK, EXIT_INPUT, EXIT_DIVERGED = 0, 2, 3
DEFAULT_SIZE = (1280, 720)
PANEL_WIDTH_PX = 380  # the panel sits at the top left; sessions give its height in pixels
VULKAN_HINT = (
    "taichi_sph: error: the viewer needs Vulkan, which was not found "
    "(Debian/Ubuntu: apt-get install mesa-vulkan-drivers libvulkan1); or run with --headless"
)
MOVE_KEYS = {"w": (1, 0, 0), "s": (-1, 0, 0), "d": (0, 1, 0), "a": (0, -1, 0), "e": (0, 0, 1), "q": (0, 0, -1)}
ZOOM_RATE = 1.8  # field of view shrinks by this factor per second of Up held


class VulkanMissing(RuntimeError):
    pass


@contextlib.contextmanager
def held_stderr():
    """Hold what native code writes to fd 2; replay it afterwards unless ``held.drop`` is set."""
    sys.stderr.flush()
    held, saved = types.SimpleNamespace(drop=False), os.dup(2)
    with tempfile.TemporaryFile() as f:
        os.dup2(f.fileno(), 2)
        try:
            yield held
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if not held.drop:
                f.seek(0)
                sys.stderr.write(f.read().decode(errors="replace"))


def open_window(title: str, size: tuple[int, int], show: bool):
    """A GGUI window, or VulkanMissing (Taichi's own error lines dropped) where Vulkan is absent."""
    import taichi as ti

    with held_stderr() as held:
        try:
            return ti.ui.Window(title, size, vsync=show, show_window=show)
        except RuntimeError as exc:
            if "vulkan" not in str(exc).lower():
                raise
            held.drop = True
            raise VulkanMissing(str(exc)) from None


def start_camera(session, size: tuple[int, int]) -> FreeCamera:
    """The session's renderer, and a camera framing the tank right of the panel."""
    return session.make_renderer().camera(size[0] / size[1], panel_rect(size, session.panel_px)[2])


class Controls:
    """Camera input: WASD/QE move, left-drag looks, Up/Down zoom, F resets."""

    def __init__(self, camera: FreeCamera, panel):
        self.camera, self.panel, self.drag_from, self.last = camera, panel, None, time.perf_counter()

    def update(self, window) -> None:
        now = time.perf_counter()
        dt, self.last = min(now - self.last, 0.1), now
        c = self.camera
        fwd, right, up = (sum(v[k] for key, v in MOVE_KEYS.items() if window.is_pressed(key)) for k in range(3))
        if fwd or right or up:
            c.move(fwd, right, up, dt * (3.0 if window.is_pressed("Shift") else 1.0))
        if window.is_pressed("Up"):
            c.zoom(ZOOM_RATE**-dt)
        if window.is_pressed("Down"):
            c.zoom(ZOOM_RATE**dt)
        cursor = window.get_cursor_pos()
        if window.is_pressed("LMB"):
            if self.drag_from is not None:
                c.look(cursor[0] - self.drag_from[0], cursor[1] - self.drag_from[1])
                self.drag_from = cursor
            elif not in_panel(cursor, self.panel):
                self.drag_from = cursor
        else:
            self.drag_from = None


def panel_rect(size: tuple[int, int], height_px: int) -> tuple[float, float, float, float]:
    """(x, y, width, height) of the panel as fractions of the window, from the top left."""
    return 0.0, 0.0, min(PANEL_WIDTH_PX / size[0], 0.6), min(height_px / size[1], 1.0)


def in_panel(cursor, rect) -> bool:
    x, y, w, h = rect
    return x <= cursor[0] <= x + w and 1.0 - y - h <= cursor[1] <= 1.0 - y


def loop(window, session, camera: FreeCamera) -> int:
    """Events -> camera -> advance -> draw -> panel -> show, until Esc or the window closes."""
    import taichi as ti

    rect = panel_rect(window.get_window_shape(), session.panel_px)
    controls = Controls(camera, rect)
    gui, saved = window.get_gui(), 0
    while window.running:
        for event in window.get_events(ti.ui.PRESS):
            key = event.key
            if key == ti.ui.ESCAPE:
                window.running = False
            elif key == "f":
                camera.reset()
            elif key == "p":
                saved += 1
                session.pending_save = f"{session.name}-{time.strftime('%Y%m%d-%H%M%S')}-{saved:03d}.png"
            else:
                session.key(key)
        if not window.running:
            break
        controls.update(window)
        session.advance()
        session.draw(window, camera)
        with gui.sub_window("taichi_sph", *rect):
            session.panel(gui)
        if session.pending_save:
            window.save_image(session.pending_save)
            print(f"taichi_sph: saved {session.pending_save}", file=sys.stderr)
            session.pending_save = None
            continue
        window.show()
    return EXIT_OK


def render_still(window, session, path: str, size: tuple[int, int]) -> None:
    """One frame with the panel, written to ``path`` (PNG)."""
    camera = start_camera(session, size)
    gui = window.get_gui()
    for final in (False, True):  # GGUI draws the panel from the second frame on
        session.draw(window, camera)
        with gui.sub_window("taichi_sph", *panel_rect(size, session.panel_px)):
            session.panel(gui)
        if final:
            window.save_image(str(path))
        else:
            window.get_image_buffer_as_numpy()


def _quantity(args) -> str:
    return getattr(args, "color", None) or "speed"


def run_window(sim, scene, args) -> int:
    """Interactive viewer of a live simulation."""
    size = getattr(args, "size", None) or DEFAULT_SIZE
    session = LiveSession(sim, scene, _quantity(args))
    try:
        window = open_window(f"taichi_sph - {scene.name}", size, show=True)
    except VulkanMissing:
        print(VULKAN_HINT, file=sys.stderr)
        return EXIT_INPUT
    return loop(window, session, start_camera(session, size))


def screenshot(sim, scene, args) -> int:
    """Run to the scene's sim_time without a window, then save one frame as PNG."""
    from ..solvers.base import Diverged

    size = getattr(args, "size", None) or DEFAULT_SIZE
    try:
        window = open_window("taichi_sph", size, show=False)
    except VulkanMissing:
        print(VULKAN_HINT, file=sys.stderr)
        return EXIT_INPUT
    session = LiveSession(sim, scene, _quantity(args))
    code = EXIT_OK
    try:
        sim.run(scene.time.sim_time)
    except Diverged as exc:
        print(f"taichi_sph: diverged at {exc}; the screenshot shows that state", file=sys.stderr)
        code = EXIT_DIVERGED
    session.paused = True
    render_still(window, session, args.screenshot, size)
    print(f"taichi_sph: wrote {args.screenshot} ({size[0]}x{size[1]}, t = {sim.t:.4g} s)")
    return code


def build_parser():
    from ..args import Parser, parse_size

    p = Parser(prog="taichi_sph view", description="Replay the saved frames of a run.")
    p.add_argument("run_dir", help="a run folder (with summary.json and frames/frame_NNNNNN.npz)")
    p.add_argument("--screenshot", metavar="PATH", help="write one frame as PNG offscreen and exit")
    p.add_argument(
        "--frame",
        type=int,
        help="frame index to show or start at, -1 the last (default: last for --screenshot, else 0)",
    )
    p.add_argument(
        "--size",
        type=parse_size,
        default=DEFAULT_SIZE,
        metavar="WxH",
        help=f"window size in pixels (default {DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]})",
    )
    p.add_argument("--color", choices=tuple(QUANTITIES), default="speed", help="quantity the colours show")
    p.add_argument("--arch", default="auto", help="Taichi backend (auto: cuda if present, else cpu)")
    return p


def check_frame(run, frame: int | None, default: int) -> int:
    """The index ``--frame`` names (-1: the last), refused out of range; that frame and
    the first (which sizes the fields) are read before Taichi starts."""
    n = len(run.frames)
    index = default if frame is None else frame
    if not -1 <= index < n:
        raise ValueError(f"--frame {frame}: the run has frames 0 to {n - 1} (or -1 for the last)")
    first = read_frame(run.frames[0], run.scene.dim)
    read_frame(run.frames[index], run.scene.dim, len(first["x"]))
    return index % n


def main(argv: list[str]) -> int:
    from .. import backend

    args = build_parser().parse_args(argv)
    try:
        size = args.size
        run = load_run(args.run_dir)
        arch = backend.resolve_arch(args.arch)
        start = check_frame(run, args.frame, -1 if args.screenshot else 0)
    except (ValueError, OSError) as exc:
        print(f"taichi_sph: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_INPUT
    if not args.screenshot and not backend.display_available():
        print(
            "taichi_sph: error: no display for the viewer (use --screenshot PATH to render offscreen)", file=sys.stderr
        )
        return EXIT_INPUT
    backend.init_taichi(arch)
    try:
        session = ReplaySession(run, args.color, start)
    except ValueError as exc:  # (frames checked above; one may change meanwhile)
        print(f"taichi_sph: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_INPUT
    try:
        window = open_window(f"taichi_sph - replay {run.scene.name}", size, show=not args.screenshot)
    except VulkanMissing:
        print(VULKAN_HINT, file=sys.stderr)
        return EXIT_INPUT
    if args.screenshot:
        session.paused = True
        render_still(window, session, args.screenshot, size)
        print(f"taichi_sph: wrote {args.screenshot} (frame {session.index + 1} of {len(run.frames)})")
        return EXIT_OK
    try:
        return loop(window, session, start_camera(session, size))
    except RunError as exc:  # a frame found corrupt while replaying
        print(f"taichi_sph: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_INPUT
