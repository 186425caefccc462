"""What the viewer shows: a live simulation or the saved frames of a run.

Both sessions own a Renderer (``make_renderer``) and offer ``key(k)``, ``advance()``,
``draw(window, camera)`` and ``panel(gui)``; the viewer's loop owns the window, the
camera and the event queue.
"""

from __future__ import annotations

import json
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import taichi as ti

from ..boundary import make_boundary
from ..io import load_frame, read_frames
from ..scene import parse_scene
from .colors import QUANTITIES
from .render import Renderer, quantity_label

FRAME_BUDGET_S = 1.0 / 30.0  # wall time per frame spent stepping, so the window stays responsive
MAX_SIM_PER_FRAME_S = 0.05  # never advance more than real time, and at most this much per frame
CAMERA_HELP = "drag: look  WASD/QE: move  Up/Down: zoom\nF: reset view  P: save PNG  Esc: quit"
OTHER_SOLVER = {"wcsph": "pcisph", "pcisph": "wcsph"}


class Rate:
    """An exponential moving average of count per second."""

    def __init__(self, weight: float = 0.1):
        self.value, self.weight = 0.0, weight

    def add(self, count: float, seconds: float) -> None:
        if seconds > 0:
            sample = count / seconds
            self.value = sample if not self.value else self.value + self.weight * (sample - self.value)


class Session:
    name = "taichi_sph"
    pending_save = None

    def __init__(self, quantity: str):
        self.quantity = quantity
        self.paused = False
        self.show_boundary = False
        self.fps = Rate()
        self.last_frame = time.perf_counter()

    def tick(self) -> float:
        now = time.perf_counter()
        wall, self.last_frame = now - self.last_frame, now
        self.fps.add(1, wall)
        return wall

    def fps_text(self) -> str:
        return f"{self.fps.value:.1f}" if self.fps.value else "-"

    def key(self, k: str) -> None:
        if k == " ":
            self.paused = not self.paused
        elif k == "c":
            names = list(QUANTITIES)
            self.quantity = names[(names.index(self.quantity) + 1) % len(names)]
        elif k == "b":
            self.show_boundary = not self.show_boundary

    def legend(self, gui, lo: float, hi: float) -> None:
        gui.text(f"colour: {quantity_label(self.quantity)}  [C]")
        gui.text(f"  bar top {hi:.4g}, bottom {lo:.4g}")
        self.show_boundary = gui.checkbox("boundary particles [B]", self.show_boundary)


class LiveSession(Session):
    panel_px = 430

    def __init__(self, sim, scene, quantity: str = "speed"):
        super().__init__(quantity)
        self.sim, self.scene, self.name = sim, scene, scene.name
        self.next_solver = sim.solver_name
        self.viscosity0 = sim.solver.viscosity
        self.gravity_factor, self.dt_scale = 1.0, 1.0
        self.steps, self.ratio = Rate(), Rate()
        self.message = ""

    def make_renderer(self) -> Renderer:
        s = self.sim.state
        self.renderer = Renderer(self.scene, s.n_fluid, s.n_boundary)
        self.renderer.set_boundary(s.x, s.n_fluid)
        return self.renderer

    def key(self, k: str) -> None:
        if k in ("n", "."):
            if self.paused:
                self._steps(1)
        elif k == "r":
            self.restart()
        elif k == "Tab":
            self.next_solver = OTHER_SOLVER[self.next_solver]
        elif k in ("1", "2"):
            self.next_solver = ("wcsph", "pcisph")[int(k) - 1]
        else:
            super().key(k)

    def restart(self, solver: str | None = None) -> None:
        from ..simulation import Simulation

        viscosity = self.sim.solver.viscosity
        self.next_solver = solver or self.next_solver
        self.sim = Simulation(self.scene, solver=self.next_solver)
        self.sim.solver.viscosity = viscosity
        self.message = ""
        self.renderer.set_boundary(self.sim.state.x, self.sim.state.n_fluid)

    def _steps(self, n: int, wall_budget: float = float("inf"), sim_budget: float = float("inf")) -> float:
        from ..solvers.base import Diverged

        sim, start, t0 = self.sim, time.perf_counter(), self.sim.t
        sim.solver.gravity_factor = self.gravity_factor
        try:
            for _ in range(n):
                sim.dt *= self.dt_scale
                sim.step()
                if time.perf_counter() - start > wall_budget or sim.t - t0 >= sim_budget:
                    break
        except Diverged as exc:
            self.paused, self.message = True, f"diverged: {exc}; R restarts"
        return sim.t - t0

    def advance(self) -> None:
        wall = self.tick()
        if self.paused:
            return
        steps0 = self.sim.metrics.steps
        start = time.perf_counter()
        advanced = self._steps(10_000, FRAME_BUDGET_S, min(wall, MAX_SIM_PER_FRAME_S))
        self.steps.add(self.sim.metrics.steps - steps0, time.perf_counter() - start)
        self.ratio.add(advanced, wall)

    def draw(self, window, camera) -> None:
        s = self.sim.state
        self.renderer.set_fluid(s.x, s.v, s.rho, s.p, self.quantity)
        self.renderer.draw(window, camera, self.show_boundary)

    def panel(self, gui) -> None:
        sim, m = self.sim, self.sim.metrics
        last = m.last
        gui.text(f"{self.scene.name}: {sim.solver_name.upper()}, {self.scene.dim}D")
        gui.text(f"particles: {sim.state.n_fluid} fluid + {sim.state.n_boundary} boundary")
        gui.text(f"t = {sim.t:.4f} s   dt = {1e3 * sim.dt * self.dt_scale:.4f} ms   steps {m.steps}")
        steps_per_s = self.steps.value or (m.steps / m.wall_s if m.wall_s else 0.0)
        ratio = self.ratio.value or (sim.t / m.wall_s if m.wall_s else 0.0)
        gui.text(f"{steps_per_s:.0f} steps/s   {self.fps_text()} FPS   sim/wall {ratio:.3f}")
        if last is not None:
            err = f"{100 * last.density_error_avg:.3f} % mean, {100 * last.density_error_max:.2f} % max"
            gui.text(f"density error: {err}")
        if sim.solver_name == "pcisph":
            gui.text(f"PCISPH iterations: {sim.solver.last_iterations}")
        self.legend(gui, *self.renderer.range)
        solver = sim.solver
        if solver.has_viscosity:
            top = 10.0 * self.viscosity0 if self.viscosity0 > 0 else 0.01
            solver.viscosity = gui.slider_float("viscosity", solver.viscosity, 0.0, top)
        self.gravity_factor = gui.slider_float("gravity x", self.gravity_factor, 0.0, 2.0)
        self.dt_scale = gui.slider_float("time step x", self.dt_scale, 0.1, 1.0)
        gui.text("paused: Space runs, N steps" if self.paused else "running: Space pauses")
        gui.text(f"R restarts as {self.next_solver.upper()} (Tab switches)")
        if gui.button("restart WCSPH"):
            self.restart("wcsph")
        if gui.button("restart PCISPH"):
            self.restart("pcisph")
        gui.text(CAMERA_HELP)
        if self.message:
            gui.text(self.message, color=(1.0, 0.4, 0.3))


class RunError(ValueError):
    """A run folder or frame the viewer cannot replay: one line naming the file, exit 2."""


@dataclass
class Run:
    path: Path
    scene: object
    frames: list
    summary: dict


def scene_from_parameters(params: dict, name: str):
    """A Scene from ``summary.json``'s ``scene_parameters`` (``dataclasses.asdict`` of it)."""

    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None}
        return [clean(x) for x in v] if isinstance(v, (list, tuple)) else v

    data = clean(params)
    scene_name = data.pop("name", name)
    data["block"] = data.pop("blocks")
    for table in ("probe", "obstacle"):  # (the fields' names; a scene file writes [[probe]], [[obstacle]])
        if f"{table}s" in data:
            data[table] = data.pop(f"{table}s")
    return parse_scene(data, scene_name, f"{name}/summary.json")


def load_run(run_dir) -> Run:
    """A run folder's summary, scene and frame list; ValueError (naming the file) if unusable."""
    path = Path(run_dir)
    summary_path = path / "summary.json"
    if not summary_path.is_file():
        raise RunError(f"{path}: no summary.json (not a run folder)")
    try:
        summary = json.loads(summary_path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise RunError(f"{summary_path}: not a readable summary (invalid JSON: {exc})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("scene_parameters"), dict):
        raise RunError(f"{summary_path}: not a run summary (no scene_parameters)")
    frames = read_frames(path)
    if not frames:
        raise RunError(f"{path}: no frames/frame_NNNNNN.npz to replay")
    try:
        scene = scene_from_parameters(summary["scene_parameters"], str(summary.get("scene", path.name)))
    except (KeyError, TypeError, AttributeError) as exc:
        raise RunError(f"{summary_path}: scene_parameters unreadable ({type(exc).__name__}: {exc})") from None
    return Run(path, scene, frames, summary)


def read_frame(path: Path, dim: int, n: int | None = None) -> dict:
    """A saved frame checked against the run (``dim``, ``n`` fluid particles); ValueError
    naming the file if it is unreadable or of another shape."""
    try:
        frame = load_frame(path)
        x = np.asarray(frame["x"])
        n = len(x) if n is None else n
        ok = x.shape == (n, dim) and np.shape(frame["v"]) == (n, dim)
        ok = ok and np.shape(frame["rho"]) == np.shape(frame["p"]) == (n,) and np.ndim(frame["t"]) == 0
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise RunError(f"{path}: unreadable frame ({type(exc).__name__}: {exc})") from None
    if not ok:
        raise RunError(f"{path}: not a frame of this run (expected {n} particles in {dim}D)")
    return frame


@ti.data_oriented
class FrameFields:
    """One saved frame in Taichi fields, shaped like ParticleState's fluid part."""

    def __init__(self, dim: int, n: int):
        self.x, self.v = ti.Vector.field(dim, ti.f32, n), ti.Vector.field(dim, ti.f32, n)
        self.rho, self.p = ti.field(ti.f32, n), ti.field(ti.f32, n)

    def load(self, frame: dict) -> None:
        for key in ("x", "v", "rho", "p"):
            getattr(self, key).from_numpy(np.asarray(frame[key], np.float32))


class ReplaySession(Session):
    panel_px = 230

    def __init__(self, run: Run, quantity: str = "speed", start: int = 0):
        super().__init__(quantity)
        self.run, self.scene, self.name = run, run.scene, f"{run.scene.name}-replay"
        first = read_frame(run.frames[0], self.scene.dim)
        self.n_fluid = len(first["x"])
        self.fields = FrameFields(self.scene.dim, self.n_fluid)
        self.index, self.loaded, self.clock = start % len(run.frames), None, 0.0  # -1: the last
        self.frame_dt = self.scene.time.frame_dt

    def make_renderer(self) -> Renderer:
        xb = np.asarray(make_boundary(self.scene).positions(), np.float32).reshape(-1, self.scene.dim)
        self.renderer = Renderer(self.scene, self.n_fluid, len(xb))
        if len(xb):
            bx = ti.Vector.field(self.scene.dim, ti.f32, len(xb))
            bx.from_numpy(xb)
            self.renderer.set_boundary(bx, 0)
        return self.renderer

    def key(self, k: str) -> None:
        step = {"n": 1, ".": 1, "Right": 1, "Left": -1}.get(k)
        if step:
            self.paused, self.index = True, (self.index + step) % len(self.run.frames)
        elif k == "r":
            self.index, self.clock = 0, 0.0
        else:
            super().key(k)

    def advance(self) -> None:
        wall = self.tick()
        if self.paused:
            return
        self.clock += wall
        if self.clock >= self.frame_dt:
            self.clock = 0.0
            self.index = (self.index + 1) % len(self.run.frames)

    def current(self) -> dict:
        if self.loaded is None or self.loaded[0] != self.index:
            frame = read_frame(self.run.frames[self.index], self.scene.dim, self.n_fluid)
            self.fields.load(frame)
            self.loaded = (self.index, float(frame["t"]))
        return self.loaded

    def draw(self, window, camera) -> None:
        self.current()
        f = self.fields
        self.renderer.set_fluid(f.x, f.v, f.rho, f.p, self.quantity)
        self.renderer.draw(window, camera, self.show_boundary)

    def panel(self, gui) -> None:
        _, t = self.current()
        s = self.run.summary
        gui.text(f"replay {self.run.path.name}: {str(s.get('solver', '?')).upper()}, {self.scene.dim}D")
        gui.text(f"particles: {self.n_fluid} fluid; boundary from the scene")
        gui.text(f"frame {self.index + 1}/{len(self.run.frames)}   t = {t:.4f} s   {self.fps_text()} FPS")
        gui.text(f"run: {s.get('steps', '?')} steps, status {s.get('status', '?')}")
        self.legend(gui, *self.renderer.range)
        gui.text("paused: Space plays, N/Right next, Left back" if self.paused else "playing: Space pauses")
        gui.text("R rewinds")
        gui.text(CAMERA_HELP)
