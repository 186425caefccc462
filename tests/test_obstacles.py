"""Box obstacles: one-line scene errors, the fluid they displace, their boundary
particles (no doubling on the tank's walls), no fluid ever inside one through a dam break
against a box, and still water around one: at rest, with the hydrostatic pressure on
its vertical faces.

The dam break and the still water are module fixtures, one simulation per solver; the
command-line check runs the shipped 3D scene for a few steps at a coarse radius.
"""

import dataclasses
import json
import tomllib

import numpy as np
import pytest
from helpers import settled_probes

from taichi_sph import cli
from taichi_sph.boundary import make_boundary
from taichi_sph.memory import boundary_count, fluid_count
from taichi_sph.obstacles import exposed_faces, shell
from taichi_sph.particles import fluid_layout
from taichi_sph.scene import SceneError, load_scene, parse_scene
from taichi_sph.scene_files import SCENES_DIR
from taichi_sph.scene_model import UP_AXIS

RHO0, G = 1000.0, 9.81


# --- scene errors ----------------------------------------------------------------------
def _parse(**extra):
    data = {"dim": 2, "tank": {"size": [1.0, 0.8]}, "block": [{"min": [0.0, 0.0], "max": [1.0, 0.5]}]}
    return parse_scene({**data, **extra}, "bad", "bad.toml")


BAD = [  # scene keys, the text the one line must contain
    ({"obstacle": [{"min": [0.9, 0.0], "max": [1.1, 0.2]}]}, "obstacle[0]: [0.9, 1.1] on axis 0 is outside the tank"),
    ({"obstacle": [{"min": [0.4, -0.1], "max": [0.6, 0.2]}]}, "obstacle[0]: [-0.1, 0.2] on axis 1 is outside"),
    # default radius 5 mm, 2 layers: walls are 0.02 m deep
    ({"obstacle": [{"min": [0.4, 0.0], "max": [0.41, 0.2]}]}, "obstacle[0]: 0.01 m thick on axis 0, thinner than"),
    ({"obstacle": [{"min": [0.6, 0.0], "max": [0.4, 0.2]}]}, "obstacle[0]: min 0.6 >= max 0.4 on axis 0"),
    ({"obstacle": [{"min": [0.4, 0.0]}]}, "obstacle[0]: missing max (each [[obstacle]] sets min, max)"),
    ({"obstacle": [{"min": [0.4, 0.0], "max": [0.6, 0.2, 0.1]}]}, "obstacle[0].max: expected 2 components"),
    ({"obstacle": [{"min": [0.4, 0.0], "max": [0.6, 0.2], "kind": "box"}]}, "obstacle[0].kind: unknown key"),
    ({"obstacle": {"min": [0.4, 0.0], "max": [0.6, 0.2]}}, "obstacle: use one or more [[obstacle]] tables"),
    (
        {"obstacle": [{"min": [0.2, 0.0], "max": [0.5, 0.2]}, {"min": [0.4, 0.1], "max": [0.7, 0.3]}]},
        "obstacle[1]: overlaps obstacle[0]",
    ),
    (  # the block lies within r of the box on every side: nothing left
        {
            "block": [{"min": [0.3, 0.0], "max": [0.5, 0.2]}],
            "obstacle": [{"min": [0.3, 0.0], "max": [0.5, 0.2]}],
        },
        "block[0]: every particle lies within r of an obstacle (none left)",
    ),
    (
        {
            "obstacle": [{"min": [0.4, 0.0], "max": [0.6, 0.2]}],
            "probe": [{"name": "P", "kind": "pressure", "position": [0.5, 0.1]}],
        },
        "probe[0].position: inside obstacle[0]",
    ),
]


@pytest.mark.parametrize("extra,expected", BAD, ids=[e.split(":")[1].strip()[:30] for _, e in BAD])
def test_bad_obstacles_are_one_line_scene_errors(extra, expected):
    with pytest.raises(SceneError) as exc:
        _parse(**extra)
    msg = str(exc.value)
    assert msg.startswith("bad.toml: ") and expected in msg and "\n" not in msg, msg


def test_a_thin_obstacle_names_the_flag_that_made_it_thin():
    data = tomllib.loads((SCENES_DIR / "dam_break_obstacle_2d.toml").read_text())
    with pytest.raises(SceneError, match=r"^--particle-radius: obstacle\[0\]: 0\.16 m thick on axis 0"):
        parse_scene(data, "x", "x.toml", {"particles.radius": 0.05}, {"particles.radius": "--particle-radius"})


def test_probes_on_obstacle_faces_are_accepted():
    scene = _parse(
        obstacle=[{"min": [0.4, 0.0], "max": [0.6, 0.2]}],
        probe=[
            {"name": "side", "kind": "pressure", "position": [0.4, 0.1]},
            {"name": "top", "kind": "pressure", "position": [0.5, 0.2]},
        ],
    )
    assert len(scene.probes) == 2 and scene.obstacles[0].max == (0.6, 0.2)


# --- geometry: the fluid removed, the obstacle's particles -------------------------------
def _still_water_data(radius: float) -> dict:
    """still_water_2d (1.0 m wide, 0.5 m deep) with a 0.2 x 0.2 m box on the floor in the
    middle and pressure probes on its two vertical faces and on the tank's side walls,
    every 0.01 m from 0.05 to 0.15 m above the floor (a support and more from the corners)."""
    data = tomllib.loads((SCENES_DIR / "still_water_2d.toml").read_text())
    data["particles"] = {"radius": radius}
    data["obstacle"] = [{"min": [0.4, 0.0], "max": [0.6, 0.2]}]
    data["probe"] = [
        {"name": f"{face}{k}", "kind": "pressure", "position": [x, y]}
        for face, x in FACES.items()
        for k, y in enumerate(FACE_YS)
    ]
    return data


FACES = {"L": 0.4, "R": 0.6, "W": 0.0, "E": 1.0}  # m: the box's faces, the tank's walls
FACE_YS = [round(0.05 + 0.01 * k, 3) for k in range(11)]


def test_fluid_overlapping_an_obstacle_is_removed_and_counted():
    """At r = 0.01 m the box [0.4, 0.6] x [0, 0.2] grown by r holds the lattice columns
    x = 0.41..0.59 and rows y = 0.01..0.19: 10 x 10 points. The columns at x = 0.39 and
    0.61 are exactly r off the faces and stay, so the gap to the box's first row of
    particles (at 0.41 inside) is one spacing, as next to a wall."""
    scene = parse_scene(_still_water_data(0.01), "s", "s.toml")
    x, removed = fluid_layout(scene)
    assert removed == [100] and len(x) == 50 * 25 - 100 == fluid_count(scene)
    lo, hi = np.array([0.4, 0.0]), np.array([0.6, 0.2])
    gap = np.linalg.norm(np.maximum(np.maximum(lo - x, x - hi), 0.0), axis=1)
    assert gap.min() == pytest.approx(0.01)


@pytest.mark.parametrize("radius", [0.02, 0.01])
def test_obstacle_particles_do_not_double_the_tank_walls(radius):
    """The SPHERIC box stands on the floor: its particles lie inside the box, no closer to
    any of the tank's wall particles than the lattice spacing allows (none doubled on the
    floor), with tank.layers rows inside each face the fluid meets and none on the floor
    face; the counts are those the resource guard predicts."""
    scene = load_scene("dam_break_obstacle", {"particles.radius": radius})
    o = scene.obstacles[0]
    x_obs, ratio = shell(o, scene)
    walls = make_boundary(scene).positions()
    n_obs = len(x_obs)
    assert np.array_equal(walls[-n_obs:], x_obs)
    assert np.all((x_obs > o.min) & (x_obs < o.max))
    d = 2 * radius
    tank = walls[:-n_obs]
    near_floor = tank[(tank[:, UP_AXIS] > -d) & (tank[:, 0] > o.min[0] - d) & (tank[:, 0] < o.max[0] + d)]
    dist = np.linalg.norm(x_obs[:, None, :] - near_floor[None, :, :], axis=2).min()
    assert dist > 0.99 * d and ratio == pytest.approx(1.0, rel=0.02)  # a lattice spacing apart, never doubled
    assert exposed_faces(o, scene.tank.size) == [(True, True), (False, True), (True, True)]
    low_row = x_obs[:, UP_AXIS].min()
    assert low_row == pytest.approx(0.5 * o.max[UP_AXIS] / round(o.max[UP_AXIS] / d))  # half a row up: no floor rows
    assert boundary_count(scene) == len(walls) and fluid_count(scene) == len(fluid_layout(scene)[0])
    if radius <= 0.01:  # 8 x 8 x 20 rows: deeper than the layers, the box is hollow
        hollow = np.all((x_obs > np.add(o.min, 2.5 * d)) & (x_obs < np.subtract(o.max, 2.5 * d)), axis=1)
        assert not hollow.any() and n_obs < 8 * 8 * 20


# --- a dam break against the box ----------------------------------------------------------
DAM_T = 0.4  # s: the front reaches the box's face at x = 1.2 m at about 0.29 s


@pytest.fixture(
    scope="module",
    params=[("wcsph", "particles"), ("pcisph", "particles"), ("wcsph", "planes")],
    ids=["wcsph", "pcisph", "wcsph-planes"],
)
def dam_break(request, taichi_cpu):
    """dam_break_obstacle_2d at r = 0.01 m (1,250 particles) to DAM_T, every step checked:
    fluid strictly inside the box (in the f32 the positions are stored in), on its closed
    box (the backstop's face), and the probe on its face. With plane walls the box is
    grown by r, as the tank's faces are."""
    from taichi_sph.probes import ProbeSet
    from taichi_sph.simulation import Simulation, particle_mass

    solver, boundary = request.param
    scene = load_scene("dam_break_obstacle_2d", {"particles.radius": 0.01, "tank.boundary": boundary})
    sim = Simulation(scene, solver=solver)
    probes = ProbeSet(scene.probes, sim.solver, sim.state)
    grow = scene.particles.radius if boundary == "planes" else 0.0
    lo = np.float32(np.subtract(scene.obstacles[0].min, grow))
    hi = np.float32(np.add(scene.obstacles[0].max, grow))
    rec = {"inside": 0, "on_box": 0, "particle_steps": 0, "n_fluid": set(), "p1": []}

    def check(s):
        x = s.state.x.to_numpy()[: s.state.n_fluid]
        rec["inside"] += int(np.all((x > lo) & (x < hi), axis=1).sum())
        rec["on_box"] += int(np.all((x >= lo) & (x <= hi), axis=1).sum())
        rec["particle_steps"] += len(x)
        rec["n_fluid"].add(s.state.n_fluid)
        rec["p1"].append((s.t, float(probes.sample()[0])))

    m0 = np.float32(particle_mass(scene))
    sim.run(DAM_T, on_step=check)
    return sim, rec, m0


def test_no_fluid_particle_is_ever_inside_the_obstacle(dam_break):
    sim, rec, _ = dam_break
    assert sim.t >= DAM_T - 1e-9 and rec["particle_steps"] > 100 * sim.state.n_fluid
    assert rec["inside"] == 0
    if sim.scene.tank.boundary == "particles":
        # the boundary particles hold the fluid off; the box's clamp is a rare backstop
        # (measured: 25 particle-steps WCSPH, 1 PCISPH, of ~3M and ~0.6M)
        assert rec["on_box"] < 1e-4 * rec["particle_steps"]


def test_mass_is_conserved(dam_break):
    sim, rec, m0 = dam_break
    assert rec["n_fluid"] == {1250}
    m = sim.state.fluid("m")
    assert len(m) == 1250 and np.all(m == m0)


def test_the_probe_on_the_box_feels_the_impact(dam_break):
    """P1 on the box's face reads no pressure until the front arrives (0.29 s measured),
    then the impact: above rho0 g times the column's height (1 m) at its peak (measured
    with boundary particles: 16 rho0 g H WCSPH, 9 PCISPH)."""
    sim, rec, _ = dam_break
    t, p1 = np.array(rec["p1"]).T
    assert np.all(p1[t < 0.25] == 0.0)
    assert p1.max() > RHO0 * G * sim.scene.fluid_height


# --- still water around the box -----------------------------------------------------------
SETTLED = (1.0, 1.5)  # s, the window probe readings are averaged over (gravity ramped up by 0.5 s)


@pytest.fixture(scope="module", params=["wcsph", "pcisph"])
def still(request, taichi_cpu):
    """Still water 0.5 m deep around the box at r = 5 mm (4,600 particles, 400 removed
    for the box), its probes averaged over SETTLED; (sim, mean reading per probe, depth)."""
    scene = parse_scene(_still_water_data(0.005), "still_water_obstacle_2d", "still_water_obstacle_2d.toml")
    sim, _, mean = settled_probes(scene, request.param, SETTLED)
    o = scene.obstacles[0]
    box_area = np.prod(np.subtract(o.max, o.min))  # below the surface: it raises the level by its area
    depth = (sim.state.n_fluid * (2 * scene.particles.radius) ** 2 + box_area) / scene.tank.size[0]
    return sim, mean, depth


def test_still_water_around_the_obstacle_stays_still(still):
    """Kinetic energy below 1e-4 of the layer's potential energy scale m g H / 2
    (test_still_water allows 1e-3; measured 7.6e-6 WCSPH, 1.1e-5 PCISPH)."""
    sim, _, depth = still
    assert sim.summary()["fluid_removed_by_obstacles"] == [400] and sim.state.n_fluid == 4600
    mass = sim.state.n_fluid * float(sim.state.fluid("m")[0])
    assert sim.kinetic_energy() < 1e-4 * mass * G * depth / 2
    x = sim.state.fluid("x")
    o = sim.scene.obstacles[0]
    assert not np.any(np.all((x > np.float32(o.min)) & (x < np.float32(o.max)), axis=1))


def _face_errors(sim, mean, depth) -> dict:
    """Per face (FACES), the mean over its probes of p / (rho0 g (H - y)) - 1."""
    out = {}
    for face in FACES:
        k = [i for i, p in enumerate(sim.scene.probes) if p.name.rstrip("0123456789") == face]
        exact = np.array([RHO0 * G * (depth - sim.scene.probes[i].position[UP_AXIS]) for i in k])
        out[face] = float(np.mean(mean[k] / exact - 1))
    return out


def test_pressure_on_the_obstacle_face_is_hydrostatic(still):
    """Probes on the box's vertical faces, averaged over y = 0.05..0.15 m and SETTLED,
    read rho0 g (H - y) within 2 % (measured: WCSPH +1.5 / +1.7 %, PCISPH +0.9 / +0.8 %
    on the faces towards and away from x = 0), and read as the tank's own side walls do
    within 1 % (walls measured: WCSPH +1.7 / +2.1 %, PCISPH +0.9 / +1.1 %). A single probe
    strays up to 4.5 % with the lattice rows it sits between; at r = 0.01 m the faces read
    +2.5-3.2 % and the walls +2.5-3.9 %: the boundary's bias, not the obstacle's."""
    sim, mean, depth = still
    err = _face_errors(sim, mean, depth)
    for face in ("L", "R"):
        assert abs(err[face]) < 0.02, f"{sim.solver_name}: face {face} {100 * err[face]:+.2f} %"
    walls = (err["W"] + err["E"]) / 2
    assert abs((err["L"] + err["R"]) / 2 - walls) < 0.01, err


# --- the shipped scenes through the command line -------------------------------------------
def test_the_3d_scene_runs_with_its_probes_and_lists_the_obstacle(tmp_path, capsys):
    """The SPHERIC Test 2 scene at r = 0.04 m (the coarsest its 0.161 m box allows) for a
    few steps: probes.csv has P1 and P3, summary.json the obstacle (which the viewer's
    replay reads back) and the count removed (none: the column is clear of the box)."""
    from taichi_sph.viewer.session import scene_from_parameters

    out = tmp_path / "run"
    argv = ["dam_break_obstacle", "--particle-radius", "0.04", "--sim-time", "0.004", "--headless", "--no-progress"]
    assert cli.main([*argv, "--out", str(out)]) == cli.EXIT_OK
    assert "fluid (0 removed by obstacles)" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fluid_removed_by_obstacles"] == [0] and summary["solver"] == "pcisph"
    assert summary["scene_parameters"]["obstacles"] == [{"min": [2.42, 0.0, 0.3], "max": [2.58, 0.161, 0.7]}]
    scene = load_scene("dam_break_obstacle", {"particles.radius": 0.04, "time.sim_time": 0.004})
    assert scene_from_parameters(summary["scene_parameters"], scene.name) == scene
    assert dataclasses.asdict(scene)["probes"][0]["position"] == (2.42, 0.021, 0.5)
    lines = (out / "probes.csv").read_text().splitlines()
    assert lines[0] == "t,P1,P3" and len(lines) > 2
