"""The SPH pressure acceleration of the exact hydrostatic field on a settled
still_water_2d (WCSPH, 1,250 particles, t = 1.5 s), the arrangement's gradient moment and
sum_j V_j grad W_ij, averaged over the bulk (docs/validation.md, Hydrostatics).

    python docs/notes/2026-12-22-hydrostatic-gradient.py
"""

import math
import sys
from pathlib import Path

import numpy as np
import taichi as ti

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from taichi_sph.scene import load_scene
from taichi_sph.simulation import Simulation

ti.init(arch=ti.cpu)
scene = load_scene("still_water_2d")
sim = Simulation(scene, solver="wcsph")
sim.run(1.5)
s, n = sim.state, sim.state.n_fluid
x = s.x.to_numpy()[: s.n].astype(float)
m = s.m.to_numpy()[: s.n].astype(float)
rho = s.rho.to_numpy()[: s.n].astype(float)
rho[n:] = scene.physics.rest_density  # walls act with rho0
depth = n * (2 * scene.particles.radius) ** 2 / scene.tank.size[0]
h = sim.solver.support
sigma = 40 / (7 * math.pi * h * h)  # cubic spline, 2D, support h


def dW(r):
    q = r / h
    return sigma * np.where(q <= 0.5, 6 * (3 * q * q - 2 * q), -6 * np.maximum(1 - q, 0) ** 2) * (q <= 1) / h


exact = scene.physics.rest_density * 9.81 * (depth - x[:, 1])
bulk = np.where((x[:n, 1] > 0.1) & (x[:n, 1] < depth - 0.1) & (x[:n, 0] > 0.1) & (x[:n, 0] < 0.9))[0]
a_y, moment, grad_sum = [], [], []
for i in bulk:
    d = x[i] - x
    r = np.linalg.norm(d, axis=1)
    k = (r > 0) & (r < h)
    grad = (dW(r[k]) / r[k])[:, None] * d[k]
    V = m[k] / rho[k]
    a = -(m[k][:, None] * (exact[i] / rho[i] ** 2 + exact[k] / rho[k] ** 2)[:, None] * grad).sum(0)
    a_y.append(a[1])
    moment.append(-(V * d[k][:, 1] ** 2 * dW(r[k]) / r[k]).sum())
    grad_sum.append((V[:, None] * grad).sum(0)[1])
print(f"pressure acceleration of rho0 g (H - y): {np.mean(a_y) / 9.81:.3f} g")
print(f"gradient moment M_yy: {np.mean(moment):.3f} (1 for a consistent gradient)")
print(f"sum_j V_j grad_y W_ij: {np.mean(grad_sum):.3f} /m (0 for a consistent gradient)")
