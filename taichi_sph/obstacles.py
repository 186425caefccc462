"""Box obstacles in the tank: their boundary particles, the fluid they displace, and
their scene checks. Numpy only, no Taichi: the scene and the resource guard count with
the same functions the simulation lays particles out with.

An obstacle is an axis-aligned box ``[[obstacle]] min, max`` of solid. With particle
walls it is sampled like the tank's walls (Akinci et al. 2012): its own lattice, fitted
to the box as ``boundary._axis_points`` fits the tank (spacing ~2r, the first row half a
spacing inside each face, as the tank's first row is half a spacing behind its faces),
``tank.layers`` rows deep inside every face the fluid can reach. A face on a tank wall
(the floor under a box standing on it) gets no rows: the wall's own particles are
behind it, and rows there would double them. The inside deeper than the layers stays
hollow: with the default layers = 2 and support 4r the rows reach a support deep, as
the tank's do.

Fluid: a lattice point of a block closer than r to an obstacle along every axis, i.e.
inside the box grown by r on each side, is removed. A fluid particle kept is then at
least r from the face and so at least 2r (one lattice spacing) from the obstacle's first
row of particles: the same gap as next to a tank wall, whose blocks keep the lattice
cells that fit inside the tank. The grown box (not the rounded one at distance r) keeps
counts a product over axes, exact without laying the lattice out (``fluid_left``).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from .scene import SceneError

EPS = 1e-6  # fraction of the spacing below which two coordinates count as one


def block_axes(block, spacing: float) -> list[np.ndarray]:
    """Per axis, the coordinates of a block's lattice points: spacing 2r anchored at the
    tank origin, the whole cells that fit in the block (at least one per axis)."""
    axes = []
    for a, b in zip(block.min, block.max):
        lo = math.ceil(a / spacing - EPS) * spacing
        hi = max(math.floor(b / spacing + EPS) * spacing, lo + spacing)
        n = max(1, round((hi - lo) / spacing))
        axes.append(lo + (np.arange(n) + 0.5) * spacing)
    return axes


def grown(scene) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each obstacle's box grown by r (less EPS: a lattice point exactly r off stays),
    the region no fluid particle starts in."""
    r = scene.particles.radius
    margin = r * (1.0 - 2.0 * EPS)
    return [(np.asarray(o.min) - margin, np.asarray(o.max) + margin) for o in scene.obstacles]


def _axis_masks(axes, boxes) -> list[np.ndarray]:
    """Per axis, a bit mask per coordinate: bit j set where box j's open interval holds it."""
    masks = []
    for d, c in enumerate(axes):
        m = np.zeros(len(c), dtype=np.int64)
        for j, (lo, hi) in enumerate(boxes):
            m |= ((c > lo[d]) & (c < hi[d])).astype(np.int64) << j
        masks.append(m)
    return masks


def fluid_left(scene, block) -> tuple[int, int]:
    """(points of the block's lattice, those outside every grown obstacle), counted over
    the distinct per-axis masks: a point is removed iff its axes' masks share a bit."""
    axes = block_axes(block, 2.0 * scene.particles.radius)
    total = math.prod(len(c) for c in axes)
    masks = [np.unique(m, return_counts=True) for m in _axis_masks(axes, grown(scene))]
    left = 0
    for combo in itertools.product(*(zip(*m) for m in masks)):
        common = -1
        for bits, _ in combo:
            common &= int(bits)
        if not common:
            left += math.prod(int(n) for _, n in combo)
    return total, left


def keep_fluid(x: np.ndarray, scene) -> np.ndarray:
    """Mask of the fluid points x (n, dim) outside every grown obstacle."""
    keep = np.ones(len(x), dtype=bool)
    for lo, hi in grown(scene):
        keep &= ~np.all((x > lo) & (x < hi), axis=1)
    return keep


def exposed_faces(obstacle, tank_size) -> list[tuple[bool, bool]]:
    """Per axis, whether the (lower, upper) face can meet fluid: not on a tank wall."""
    tol = [EPS * max(s, 1.0) for s in tank_size]
    return [(lo > t, hi < s - t) for lo, hi, s, t in zip(obstacle.min, obstacle.max, tank_size, tol)]


def _obstacle_axes(obstacle, spacing: float):
    """Per axis the rows inside the box: count n, fitted spacing s = extent / n."""
    n = [max(1, round((b - a) / spacing)) for a, b in zip(obstacle.min, obstacle.max)]
    return n, [(b - a) / k for a, b, k in zip(obstacle.min, obstacle.max, n)]


def shell(obstacle, scene) -> tuple[np.ndarray, float]:
    """(boundary particles of one obstacle, their lattice cell volume / (2r)^dim): the
    points of the box's fitted lattice within ``tank.layers`` rows of an exposed face."""
    d, layers = 2.0 * scene.particles.radius, scene.tank.layers
    n, s = _obstacle_axes(obstacle, d)
    axes = [a + (np.arange(k) + 0.5) * h for a, k, h in zip(obstacle.min, n, s)]
    rows = np.stack(np.meshgrid(*(np.arange(k) for k in n), indexing="ij"), axis=-1).reshape(-1, len(n))
    near = np.zeros(len(rows), dtype=bool)
    for axis, (lo, hi) in enumerate(exposed_faces(obstacle, scene.tank.size)):
        if lo:
            near |= rows[:, axis] < layers
        if hi:
            near |= rows[:, axis] >= n[axis] - layers
    points = np.stack([axes[a][rows[near, a]] for a in range(len(n))], axis=-1)
    return points, float(np.prod(s)) / d**scene.dim


def shell_count(obstacle, scene) -> int:
    """len(shell(...)[0]) without the lattice: all rows minus the hollow inside."""
    n, _ = _obstacle_axes(obstacle, 2.0 * scene.particles.radius)
    layers = scene.tank.layers
    inner = [max(0, k - layers * (lo + hi)) for k, (lo, hi) in zip(n, exposed_faces(obstacle, scene.tank.size))]
    return math.prod(n) - math.prod(inner)


def inside(point, obstacle, tol: float = 0.0) -> bool:
    """Whether point lies in the box deeper than tol on every axis (a face point does not)."""
    return all(lo + tol < c < hi - tol for c, lo, hi in zip(point, obstacle.min, obstacle.max))


def check_obstacles(scene, at) -> None:
    """Each obstacle in the tank and at least as thick as the walls along every axis
    (tank.layers rows of 2r), none overlapping another, no probe inside one, and no fluid
    block left empty by them. ``at(key, *causes)`` names the key (scene._locator)."""
    r, layers = scene.particles.radius, scene.tank.layers
    for k, o in enumerate(scene.obstacles):
        for i, (lo, hi, size) in enumerate(zip(o.min, o.max, scene.tank.size)):
            if lo < -1e-9 or hi > size + 1e-9:
                raise SceneError(
                    f"{at(f'obstacle[{k}]', 'tank.size')}: [{lo}, {hi}] on axis {i} is outside the tank [0, {size}]"
                )
            if hi <= lo:
                raise SceneError(f"{at(f'obstacle[{k}]')}: min {lo} >= max {hi} on axis {i}")
            if hi - lo < layers * 2 * r * (1 - EPS):
                raise SceneError(
                    f"{at(f'obstacle[{k}]', 'particles.radius', 'tank.layers')}: {hi - lo:.6g} m thick on axis {i}, "
                    f"thinner than the walls' tank.layers x 2r = {layers * 2 * r:.6g} m"
                )
        for j, other in enumerate(scene.obstacles[:k]):
            if all(a_lo < b_hi and b_lo < a_hi for a_lo, a_hi, b_lo, b_hi in zip(o.min, o.max, other.min, other.max)):
                raise SceneError(f"{at(f'obstacle[{k}]')}: overlaps obstacle[{j}] (their particles would interleave)")
    for k, probe in enumerate(scene.probes):
        for j, o in enumerate(scene.obstacles):
            if inside(probe.position, o, tol=1e-9):
                raise SceneError(f"{at(f'probe[{k}].position')}: inside obstacle[{j}] (a probe sits on its faces)")
    for k, b in enumerate(scene.blocks):
        if scene.obstacles and fluid_left(scene, b)[1] == 0:
            raise SceneError(
                f"{at(f'block[{k}]', 'particles.radius')}: every particle lies within r of an obstacle (none left)"
            )
