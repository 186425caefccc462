"""Draws particles, the tank and a colour bar into a GGUI window.

Positions and colours live in Taichi fields filled by kernels each frame (no per-frame
``to_numpy``). 2D scenes are drawn in the plane z = 0 of a 3D scene, seen face-on.
The caller creates the window; nothing here imports ``ti.ui`` before ``draw``.
"""

import itertools

import numpy as np
import taichi as ti

from .camera import FreeCamera
from .colors import QUANTITIES, ColorMap

BACKGROUND = (0.11, 0.12, 0.14)
TANK_COLOR = (0.75, 0.75, 0.78)
BOUNDARY_COLOR = (0.55, 0.55, 0.58)
COLORBAR = (0.955, 0.975, 0.12, 0.88)  # x0, x1, y0, y1 as fractions of the canvas (y up)
COLORBAR_STEPS = 64


def up_axis(gravity) -> int:
    """The axis gravity acts along (the last one when there is no gravity)."""
    g = np.abs(np.asarray(gravity, float))
    return int(np.argmax(g)) if g.any() else len(g) - 1


def tank_edges(size) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (k, 3), line indices) of the tank's outline: a rectangle in 2D, a box in 3D."""
    dim = len(size)
    corners = np.array(list(itertools.product((0.0, 1.0), repeat=dim))) * np.asarray(size)
    edges = [
        (a, b)
        for a, b in itertools.combinations(range(len(corners)), 2)
        if np.count_nonzero(corners[a] != corners[b]) == 1
    ]
    verts = np.zeros((len(corners), 3), np.float32)
    verts[:, :dim] = corners
    return verts, np.array(edges, np.int32).ravel()


def colorbar_triangles(rgb: np.ndarray, box=COLORBAR, steps: int = COLORBAR_STEPS):
    """(vertices (6 steps, 2), colours (6 steps, 3)) of a vertical bar, low values at the bottom."""
    x0, x1, y0, y1 = box
    idx = np.linspace(0, len(rgb) - 1, steps + 1).round().astype(int)
    ys = np.linspace(y0, y1, steps + 1)
    verts, cols = [], []
    for k in range(steps):
        a, b = ys[k], ys[k + 1]
        verts += [(x0, a), (x1, a), (x1, b), (x0, a), (x1, b), (x0, b)]
        ca, cb = rgb[idx[k]], rgb[idx[k + 1]]
        cols += [ca, ca, cb, ca, cb, cb]
    return np.array(verts, np.float32), np.array(cols, np.float32)


def _vector_field(data: np.ndarray, dtype=ti.f32):
    f = ti.Vector.field(data.shape[1], dtype, len(data))
    f.from_numpy(data)
    return f


@ti.data_oriented
class Renderer:
    def __init__(self, scene, n_fluid: int, n_boundary: int, cmap: str = "viridis"):
        self.dim, self.n_fluid, self.n_boundary = scene.dim, n_fluid, n_boundary
        self.radius = scene.particles.radius
        self.rho0 = scene.physics.rest_density
        self.up = up_axis(scene.gravity)
        self.tank = tuple(scene.tank.size)
        n = max(n_fluid + n_boundary, 1)
        self.pos = ti.Vector.field(3, ti.f32, n)
        self.color = ti.Vector.field(3, ti.f32, n)
        self.q = ti.field(ti.f32, max(n_fluid, 1))
        self.cmap = ColorMap(cmap)
        verts, idx = tank_edges(self.tank)
        self.tank_verts = _vector_field(verts)
        self.tank_idx = ti.field(ti.i32, len(idx))
        self.tank_idx.from_numpy(idx)
        bar_v, bar_c = colorbar_triangles(self.cmap.rgb)
        self.bar_verts, self.bar_colors = _vector_field(bar_v), _vector_field(bar_c)
        self.range = (0.0, 0.0)
        self._ti_camera = None

    def camera(self, aspect: float, left: float = 0.0) -> FreeCamera:
        """A camera framing the tank between ``left`` (fraction of the width) and the colour bar."""
        return FreeCamera(self.tank, self.up, aspect, x_range=(2.0 * left - 1.0, 2.0 * COLORBAR[0] - 1.0))

    @ti.kernel
    def _pad(self, src: ti.template(), src_offset: ti.i32, dst_offset: ti.i32, n: ti.i32):
        for k in range(n):
            x = src[src_offset + k]
            p = ti.Vector([0.0, 0.0, 0.0], ti.f32)
            for d in ti.static(range(self.dim)):
                p[d] = x[d]
            self.pos[dst_offset + k] = p

    def set_boundary(self, x, offset: int) -> None:
        """Boundary positions x[offset : offset + n_boundary]; they never move."""
        if self.n_boundary:
            self._pad(x, offset, self.n_fluid, self.n_boundary)

    def set_fluid(self, x, v, rho, p, quantity: str) -> tuple[float, float]:
        """Fluid positions and colours of ``quantity``; returns its (min, max)."""
        if not self.n_fluid:
            return self.range
        self._pad(x, 0, 0, self.n_fluid)
        lo, hi = (
            float(c) for c in self.cmap.evaluate(quantity, x, v, rho, p, self.q, self.n_fluid, self.rho0, self.up)
        )
        self.cmap.apply(self.q, self.color, self.n_fluid, lo, hi)
        self.range = (lo, hi)
        return self.range

    def draw(self, window, camera: FreeCamera, show_boundary: bool = False) -> None:
        from taichi import ui

        if self._ti_camera is None:
            self._ti_camera = ui.Camera()
        camera.apply(self._ti_camera)
        scene = window.get_scene()
        scene.set_camera(self._ti_camera)
        scene.ambient_light((0.45, 0.45, 0.45))
        light = camera.position + 0.5 * np.linalg.norm(self.tank) * camera.world_up
        scene.point_light(tuple(light), (0.8, 0.8, 0.8))
        if self.n_fluid:
            scene.particles(self.pos, self.radius, per_vertex_color=self.color, index_count=self.n_fluid)
        if show_boundary and self.n_boundary:
            scene.particles(
                self.pos, self.radius, color=BOUNDARY_COLOR, index_offset=self.n_fluid, index_count=self.n_boundary
            )
        scene.lines(self.tank_verts, 2.0, indices=self.tank_idx, color=TANK_COLOR)
        canvas = window.get_canvas()
        canvas.set_background_color(BACKGROUND)
        canvas.scene(scene)
        canvas.triangles(self.bar_verts, per_vertex_color=self.bar_colors)


def quantity_label(name: str) -> str:
    return QUANTITIES[name][0]
