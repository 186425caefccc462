"""A free camera for the viewer: position plus yaw and pitch about the tank's up axis.

Pure Python (no ``ti.ui``): the viewer copies the pose into a ``ti.ui.Camera`` each frame.
The start pose frames the tank: the camera backs off along its view direction (and shifts
sideways) until every tank corner lies in the part of the image left free by the panel.
"""

import math

import numpy as np

PITCH_LIMIT = 0.49 * math.pi


def frame(corners: np.ndarray, centre: np.ndarray, basis, fov_y: float, aspect: float, x_range=(-1.0, 1.0)):
    """(d, s): the camera at centre - d front + s right sees every corner, with the corners
    between x_range[0] and x_range[1] across the image (-1 left edge, 1 right edge)."""
    front, right, up = basis
    t_y = math.tan(0.5 * fov_y)
    t_x = t_y * aspect
    q = corners - centre
    qf, qr, qu = q @ front, q @ right, q @ up

    def shift_range(d):
        z = d + qf
        return np.max(qr - x_range[1] * t_x * z), np.min(qr - x_range[0] * t_x * z)

    lo = hi = float(np.max(np.abs(qu) / t_y - qf))  # the vertical bound
    while np.subtract(*shift_range(hi)) > 0:
        hi = 2.0 * hi + 1e-6
    for _ in range(50):
        d = 0.5 * (lo + hi)
        s_lo, s_hi = shift_range(d)
        lo, hi = (d, hi) if s_lo > s_hi else (lo, d)
    s_lo, s_hi = shift_range(hi)
    return hi, 0.5 * (s_lo + s_hi)


class FreeCamera:
    """World coordinates are the scene's, padded to 3D (2D: z = 0, seen from +z)."""

    def __init__(self, tank_size, up_axis: int, aspect: float, x_range=(-1.0, 1.0), fov_deg: float = 45.0, margin=1.1):
        size = np.zeros(3)
        size[: len(tank_size)] = tank_size
        self.size, self.dim = size, len(tank_size)
        self.up_axis = up_axis if self.dim == 3 else 1
        self.world_up = np.eye(3)[self.up_axis]
        self.aspect, self.x_range, self.default_fov, self.margin = aspect, x_range, fov_deg, margin
        self.reset()

    # Yaw turns about world_up; at yaw = pitch = 0 the camera looks along -home_back.
    def _home(self) -> tuple[np.ndarray, np.ndarray]:
        """(back, side): the horizontal direction from the tank towards the default viewer, and its right."""
        if self.dim == 2:
            return np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
        horizontal = [a for a in range(3) if a != self.up_axis]
        long_axis, short_axis = sorted(horizontal, key=lambda a: -self.size[a])
        back, side = np.eye(3)[short_axis], np.eye(3)[long_axis]
        if np.dot(np.cross(side, self.world_up), back) < 0:
            back = -back
        return back, side

    def basis(self):
        back, side = self._home()
        cy, sy, cp, sp = math.cos(self.yaw), math.sin(self.yaw), math.cos(self.pitch), math.sin(self.pitch)
        horizontal = cy * -back + sy * side
        front = cp * horizontal + sp * self.world_up
        right = np.cross(front, self.world_up)
        right /= np.linalg.norm(right)
        return front, right, np.cross(right, front)

    def reset(self) -> None:
        self.fov = self.default_fov
        self.yaw, self.pitch = (0.0, 0.0) if self.dim == 2 else (0.4, -0.4)
        centre = 0.5 * self.size
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float) * self.size
        front, right, _ = self.basis()
        fov = 2.0 * math.atan(math.tan(math.radians(0.5 * self.fov)) / self.margin)
        d, s = frame(corners, centre, self.basis(), fov, self.aspect, self.x_range)
        self.position = centre - d * front + s * right
        self.speed = 0.6 * float(np.linalg.norm(self.size))  # m/s of camera motion

    def look(self, dx: float, dy: float) -> None:
        """Turn by a cursor motion in fractions of the window: a full width is half a turn."""
        self.yaw += math.pi * dx
        self.pitch = min(max(self.pitch + 0.5 * math.pi * dy, -PITCH_LIMIT), PITCH_LIMIT)

    def move(self, forward: float, right: float, up: float, dt: float) -> None:
        """Move along the view axes by (forward, right, up) in [-1, 1] for dt s."""
        f, r, _ = self.basis()
        self.position = self.position + self.speed * dt * (forward * f + right * r + up * self.world_up)

    def zoom(self, factor: float) -> None:
        """Narrow (factor < 1) or widen the field of view."""
        self.fov = min(max(self.fov * factor, 5.0), 100.0)

    def apply(self, camera) -> None:
        """Copy the pose into a ``ti.ui.Camera``."""
        f, _, _ = self.basis()
        camera.position(*self.position)
        camera.lookat(*(self.position + f))
        camera.up(*self.world_up)
        camera.fov(self.fov)
        camera.z_near(0.01 * float(np.linalg.norm(self.size)))
        camera.z_far(100.0 * float(np.linalg.norm(self.size)))
