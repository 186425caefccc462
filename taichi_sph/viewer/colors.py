"""Colour maps from matplotlib's tables, uploaded once to a Taichi field, and the
per-particle quantities the viewer colours by.

A value q maps to entry round((q - lo) / (hi - lo) (n - 1)) of an n-entry table, so the
minimum lands on the first entry and the maximum on the last.
"""

import numpy as np
import taichi as ti

TABLE_SIZE = 256


def colormap_table(name: str = "viridis", n: int = TABLE_SIZE) -> np.ndarray:
    """(n, 3) float32 RGB in [0, 1] from matplotlib's colour map ``name``."""
    import matplotlib

    return matplotlib.colormaps[name](np.linspace(0.0, 1.0, n))[:, :3].astype(np.float32)


@ti.func
def speed(x, v, rho, p, rho0, up):
    return v.norm()


@ti.func
def density_error(x, v, rho, p, rho0, up):
    return 100.0 * (rho / rho0 - 1.0)


@ti.func
def pressure(x, v, rho, p, rho0, up):
    return p


@ti.func
def height(x, v, rho, p, rho0, up):
    return x[up]


QUANTITIES = {  # name -> (label with unit, per-particle value)
    "speed": ("speed |v| [m/s]", speed),
    "density_error": ("density error rho/rho0 - 1 [%]", density_error),
    "pressure": ("pressure p [Pa]", pressure),
    "height": ("height [m]", height),
}


@ti.data_oriented
class ColorMap:
    def __init__(self, name: str = "viridis", n: int = TABLE_SIZE):
        self.name = name
        self.rgb = colormap_table(name, n)
        self.table = ti.Vector.field(3, ti.f32, n)
        self.table.from_numpy(self.rgb)

    @ti.kernel
    def evaluate(
        self,
        which: ti.template(),
        x: ti.template(),
        v: ti.template(),
        rho: ti.template(),
        p: ti.template(),
        q: ti.template(),
        n: ti.i32,
        rho0: ti.f32,
        up: ti.template(),
    ) -> ti.types.vector(2, ti.f32):
        """q[i] = QUANTITIES[which](particle i) for i < n; returns (min, max)."""
        lo, hi = ti.math.inf, -ti.math.inf
        for i in range(n):
            value = ti.cast(ti.static(QUANTITIES[which][1])(x[i], v[i], rho[i], p[i], rho0, up), ti.f32)
            q[i] = value
            ti.atomic_min(lo, value)
            ti.atomic_max(hi, value)
        return ti.Vector([lo, hi])

    @ti.kernel
    def apply(self, q: ti.template(), colors: ti.template(), n: ti.i32, lo: ti.f32, hi: ti.f32):
        """colors[i] = table entry of q[i] on the range [lo, hi]; hi == lo gives the middle."""
        last = self.table.shape[0] - 1
        for i in range(n):
            s = 0.5
            if hi > lo:
                s = (q[i] - lo) / (hi - lo)
            k = ti.cast(ti.round(ti.math.clamp(s, 0.0, 1.0) * last), ti.i32)
            colors[i] = self.table[k]
