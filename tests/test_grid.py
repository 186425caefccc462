"""The hashed grid's neighbour loop finds exactly the brute-force neighbour sets."""

import numpy as np
import pytest
import taichi as ti

from taichi_sph.grid import LIST_PAD, HashGrid
from taichi_sph.grid_layout import SCAN_BLOCK
from taichi_sph.scan import exclusive_scan

SUPPORT = 0.1  # m


def neighbour_sets(
    X: np.ndarray,
    dim: int,
    n_moving: int | None = None,
    slots: int = 32,
    linear: bool = True,
    skin: float = 0.0,
    X_now: np.ndarray | None = None,
    padded: bool = False,
    grids: list | None = None,
):
    """Neighbours within SUPPORT found by the grid: built at X with a list radius of
    (1 + skin) SUPPORT, then walked at positions X_now (default X). ``padded``: the lists
    are padded with a ghost at slot n, far away (the grid is appended to ``grids``)."""
    n = len(X)
    x = ti.Vector.field(dim, ti.f32, n + 1)
    ghost = np.full((1, dim), 1.0e3)
    x.from_numpy(np.concatenate([X, ghost]).astype(np.float32))
    domain = (0.3,) * dim if linear else None  # linear hash over a box (particles may lie outside)
    grid = HashGrid(n, dim, (1.0 + skin) * SUPPORT, list_slots=slots, domain=domain, pad_with=n if padded else None)
    if grids is not None:
        grids.append(grid)
    count = ti.field(ti.i32, n)
    id_sum = ti.field(ti.i64, n)
    id_sq = ti.field(ti.i64, n)

    @ti.func
    def visit(i, j, r_ij, acc: ti.template()):
        if r_ij.norm_sqr() < SUPPORT * SUPPORT:
            acc[0] += 1
            acc[1] += j
            acc[2] += j * j

    @ti.kernel
    def run():
        for i in range(n):
            acc = ti.Vector([0, 0, 0], ti.i64)
            grid.for_each_neighbor(i, x, visit, acc)
            count[i], id_sum[i], id_sq[i] = acc[0], acc[1], acc[2]

    grid.build(x, n, n_moving)
    if X_now is not None:
        x.from_numpy(np.concatenate([X_now, ghost]).astype(np.float32))
    run()
    return count.to_numpy(), id_sum.to_numpy(), id_sq.to_numpy()


def brute_force(X: np.ndarray, n_moving: int | None = None):
    X32 = X.astype(np.float32)
    d2 = ((X32[:, None, :] - X32[None, :, :]) ** 2).sum(-1)
    m = (d2 < np.float32(SUPPORT * SUPPORT)) & ~np.eye(len(X), dtype=bool)
    if n_moving is not None:  # static particles list only their moving neighbours
        m[n_moving:, n_moving:] = False
    ids = np.arange(len(X), dtype=np.int64)
    return m.sum(1), (m * ids).sum(1), (m * ids * ids).sum(1)


@pytest.mark.parametrize("linear", [True, False], ids=["linear_hash", "xor_hash"])
@pytest.mark.parametrize("dim", [2, 3])
def test_random_particles_match_brute_force(dim, linear):
    rng = np.random.default_rng(dim)
    X = rng.uniform(-0.25, 0.45, (2500, dim))
    X[:60] = rng.uniform(0, 0.01, (60, dim))  # many particles in one cell
    X[60:80] = 0.0  # coincident particles, corner of a cell
    X[80:100, 0] = SUPPORT * np.arange(20) * 0.5  # on cell edges
    for got, want in zip(neighbour_sets(X, dim, linear=linear), brute_force(X)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("dim", [2, 3])
def test_padded_lists_visit_the_same_neighbours(dim):
    """Lists padded with the ghost to whole SIMD widths (the solvers' CPU lists): the
    loops find exactly the brute-force neighbours, each list that can take its padding
    is a whole number of LIST_PAD long, and its padding is the ghost."""
    rng = np.random.default_rng(20 + dim)
    X = rng.uniform(0.0, 2.0 if dim == 2 else 0.63, (1500, dim))  # 12 (2D), 25 (3D) neighbours
    X[:40] = rng.uniform(0, 0.01, (40, dim))  # these lists overflow their slots
    grids = []
    got = neighbour_sets(X, dim, slots=32 if dim == 2 else 56, padded=True, grids=grids)
    for g, w in zip(got, brute_force(X)):
        np.testing.assert_array_equal(g, w)
    grid, n, true_count = grids[0], len(X), brute_force(X)[0]
    assert grid.pad == LIST_PAD  # the suite runs on the CPU, where lists are padded
    length, rows = grid.n_neighbors.to_numpy(), grid.neighbors.to_numpy()
    fits = -(-true_count // LIST_PAD) * LIST_PAD <= grid.max_neighbors
    assert fits.sum() > 1000 and (~fits).sum() > 0
    np.testing.assert_array_equal(length[fits], -(-true_count[fits] // LIST_PAD) * LIST_PAD)
    np.testing.assert_array_equal(length[~fits], true_count[~fits])
    for i in np.flatnonzero(fits)[:300]:
        assert np.all(rows[i, true_count[i] : length[i]] == n)
        assert n not in rows[i, : true_count[i]]


@pytest.mark.parametrize("linear", [True, False], ids=["linear_hash", "xor_hash"])
@pytest.mark.parametrize("dim", [2, 3])
def test_hash_collisions_are_not_double_counted(dim, linear):
    # a sparse cloud over many cells: far more cells than slots per particle
    rng = np.random.default_rng(10 + dim)
    X = rng.uniform(-5.0, 5.0, (600, dim))
    X[300:] = X[:300] + rng.normal(0, 0.03, (300, dim))  # close pairs
    for got, want in zip(neighbour_sets(X, dim, linear=linear), brute_force(X)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("slots", [8, 512])  # lists overflowing (cell scans) and not
@pytest.mark.parametrize("dim", [2, 3])
def test_static_particles_list_their_moving_neighbours(dim, slots):
    rng = np.random.default_rng(20 + dim)
    X = rng.uniform(0.0, 0.4, (1500, dim))
    X[1000:1040] = X[1000]  # a crowded static spot: more neighbours than list slots
    for got, want in zip(neighbour_sets(X, dim, 1000, slots), brute_force(X, n_moving=1000)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("dim", [2, 3])
def test_lists_with_a_skin_hold_while_particles_moved_less_than_half_of_it(dim):
    """Verlet lists: built with radius (1 + skin) h, they still hold every pair closer
    than h after each particle moved up to skin h / 2 (here, every one by about that)."""
    skin = 0.3
    rng = np.random.default_rng(30 + dim)
    X = rng.uniform(0.0, 0.3, (2000, dim))
    step = rng.normal(size=X.shape)
    step *= 0.499 * skin * SUPPORT / np.linalg.norm(step, axis=1, keepdims=True)
    X_now = X + step
    got = neighbour_sets(X, dim, slots=128, skin=skin, X_now=X_now)
    for g, want in zip(got, brute_force(X_now)):
        np.testing.assert_array_equal(g, want)
    assert got[0].sum() > brute_force(X)[0].sum() / 2  # pairs exist (a meaningful test)


def test_exclusive_scan_matches_the_running_sum():
    """The sorts' chunked prefix sum (``scan_span``, here inside ``exclusive_scan``, a
    block per thread): for lengths that are and are not whole chunks and whole blocks,
    dst[k] = sum(src[:k]) for k <= n, and src is left as it was."""
    cap = 3 * SCAN_BLOCK + 11
    src, dst = ti.field(ti.i32, cap), ti.field(ti.i32, cap + 1)
    block_sum = ti.field(ti.i32, -(-cap // SCAN_BLOCK))

    @ti.kernel
    def scan(n: ti.i32):
        exclusive_scan(src, dst, block_sum, n)

    rng = np.random.default_rng(7)
    for n in (1, 7, 8, 9, SCAN_BLOCK - 1, SCAN_BLOCK, SCAN_BLOCK + 1, 2 * SCAN_BLOCK + 13, cap):
        values = rng.integers(0, 50, cap).astype(np.int32)
        src.from_numpy(values)
        dst.fill(-1)
        scan(n)
        want = np.concatenate([[0], np.cumsum(values[:n])])
        np.testing.assert_array_equal(dst.to_numpy()[: n + 1], want, err_msg=f"n = {n}")
        np.testing.assert_array_equal(src.to_numpy(), values)


@pytest.mark.parametrize("dim", [2, 3])
def test_parallel_sort_orders_every_slot_as_the_serial_sort(dim, monkeypatch):
    """The sort of large tables (and of every GPU): counted in parallel, each slot then
    put in particle order, gives the one-thread sort's order bit for bit, walls and
    lists included; forced here on a small set by lowering the serial sort's limit."""
    from taichi_sph import grid as grid_module

    rng = np.random.default_rng(40 + dim)
    X = rng.uniform(-0.02, 0.32, (3000, dim))  # some outside the hashing box's domain
    serial, parallel = [], []
    want = neighbour_sets(X, dim, n_moving=2500, grids=serial)
    monkeypatch.setattr(grid_module, "SERIAL_SORT_MAX", 0)
    got = neighbour_sets(X, dim, n_moving=2500, grids=parallel)
    assert serial[0].serial_sort and not parallel[0].serial_sort
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    for name in ("start", "sorted_id", "n_neighbors", "neighbors"):
        np.testing.assert_array_equal(getattr(parallel[0], name).to_numpy(), getattr(serial[0], name).to_numpy(), name)
