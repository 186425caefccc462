"""Probes: pressure and height against still water's hydrostatics, one-line scene errors
for bad probes, and probes.csv across a resume (no gap, no duplicate row, the same bytes
as an uninterrupted run).

The still-water probes share one simulation per solver (module fixture); the resume
check runs the real command line, four short runs of a coarse dam break.
"""

import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import settled_probes

from taichi_sph import cli, memory
from taichi_sph.probes import ProbeSet
from taichi_sph.runner import PROBES_FILE, HeadlessRun
from taichi_sph.scene import SceneError, load_scene, parse_scene, scene_to_data
from taichi_sph.scene_files import SCENES_DIR
from taichi_sph.scene_model import UP_AXIS

ROOT = Path(__file__).resolve().parent.parent
RHO0, G = 1000.0, 9.81
DEPTH = 0.5  # m, still_water_2d: 50 x 25 particles of spacing 0.02 m in a 1 m wide tank
MID = 0.25  # m, the height of the mid-depth probes
XS = [round(0.1 + 0.05 * k, 3) for k in range(17)]  # m, one support and more from the side walls
SETTLED = (1.0, 1.5)  # s, the window the readings are averaged over (gravity is ramped up by 0.5 s)


def _still_water_with_probes():
    """still_water_2d with the wall-pressure scene's kernel, Wendland's C2 at support 6r
    (dam_break_buchner), whose field is within 1 % of hydrostatic (test_wendland)."""
    data = tomllib.loads((SCENES_DIR / "still_water_2d.toml").read_text())
    data["particles"]["support_factor"] = 6.0
    data.setdefault("physics", {})["kernel"] = "wendland_c2"
    probes = [{"name": f"F{k}", "kind": "pressure", "position": [x, 0.0]} for k, x in enumerate(XS)]
    probes += [{"name": f"M{k}", "kind": "pressure", "position": [x, MID]} for k, x in enumerate(XS)]
    probes += [{"name": f"H{k}", "kind": "height", "position": [x, 0.3]} for k, x in enumerate(XS)]
    probes += [{"name": "air", "kind": "pressure", "position": [0.5, 0.75]}]  # far above the surface
    # just above it: the rows below carry to a negative pressure there, read as 0
    probes += [{"name": "above", "kind": "pressure", "position": [0.5, DEPTH + 0.03]}]
    data["probe"] = probes
    return parse_scene(data, "still_water_2d", "still_water_2d.toml")


@pytest.fixture(scope="module", params=["wcsph", "pcisph"])
def still(request, taichi_cpu):
    """(simulation, its ProbeSet, readings averaged over SETTLED, in the scene's probe order)."""
    return settled_probes(_still_water_with_probes(), request.param, SETTLED)


def _kind(sim, prefix: str) -> np.ndarray:
    return np.array([k for k, p in enumerate(sim.scene.probes) if p.name.rstrip("0123456789") == prefix])


def _wendland_weights(x, position, support):
    """Wendland's C2 (1 - q)^4 (1 + 4 q) of each particle about a probe, q = d / support
    (unnormalised: the Shepard average divides its constant out)."""
    q = np.linalg.norm(x - np.array(position), axis=1) / support
    return np.maximum(1 - q, 0) ** 4 * (1 + 4 * q) * (q < 1)


def test_probes_are_the_carried_average_and_the_column_top(still):
    """The kernel's readings equal the definitions evaluated in numpy on the same state:
    p = max(0, sum_j (p_j + rho_j g . (x - x_j)) W_j / sum_j W_j) (Wendland's C2 of support
    6r), and the highest fluid particle with >= 3 fluid neighbours within 2r of the
    probe's x, plus r."""
    sim, probes, _ = still
    got = probes.sample()
    n, r, h = sim.state.n_fluid, sim.scene.particles.radius, sim.solver.support
    x, p = sim.state.x.to_numpy()[:n].astype(np.float64), sim.state.p.to_numpy()[:n].astype(np.float64)
    rho = sim.state.rho.to_numpy()[:n].astype(np.float64)
    g = np.array(sim.scene.gravity) * sim.solver.gravity_scale
    nb = sim.state.n_neighbors.to_numpy()[:n]
    for k, probe in enumerate(sim.scene.probes):
        if probe.kind == "pressure":
            w = _wendland_weights(x, probe.position, h)
            carried = p + rho * ((np.array(probe.position) - x) @ g)
            average = (w * carried).sum() / w.sum() if w.sum() > 0 else 0.0
            assert got[k] == pytest.approx(max(average, 0.0), rel=1e-5, abs=1e-3), probe
            if probe.name == "above":
                assert average < -100.0 and got[k] == 0.0, average  # Pa: the clip at 0 acted
        else:
            column = (np.abs(x[:, 0] - probe.position[0]) <= 2 * r) & (nb >= 3)
            assert got[k] == pytest.approx(x[column, UP_AXIS].max() + r, abs=1e-6), probe
    assert got[[p.name for p in sim.scene.probes].index("air")] == 0.0
    assert np.array_equal(probes.sample(), got)  # the same state, the same bits


def test_shepard_probes_read_the_plain_average(still):
    """``output.probe_pressure = "shepard"`` reads p = sum_j p_j W_j / sum_j W_j on the same
    state. On the floor that is the first rows' pressure: below the carried reading by
    rho0 g times their kernel-weighted height, 2-3 % of rho0 g H here (r = 0.01 m, H = 0.5 m)."""
    sim, carried_probes, _ = still
    plain = ProbeSet(sim.scene.probes, sim.solver, sim.state, pressure="shepard").sample()
    carried = carried_probes.sample()
    n = sim.state.n_fluid
    x, p = sim.state.x.to_numpy()[:n].astype(np.float64), sim.state.p.to_numpy()[:n].astype(np.float64)
    for k, probe in enumerate(sim.scene.probes):
        if probe.kind == "pressure":
            w = _wendland_weights(x, probe.position, sim.solver.support)
            expected = (w * p).sum() / w.sum() if w.sum() > 0 else 0.0
            assert plain[k] == pytest.approx(expected, rel=1e-5, abs=1e-3), probe
    floor = _kind(sim, "F")
    shortfall = (carried[floor] - plain[floor]).mean() / (RHO0 * G * DEPTH)
    assert 0.02 < shortfall < 0.03, f"{sim.solver_name}: the plain average reads {100 * shortfall:.2f} % below"


def test_floor_probes_read_rho0_g_H(still):
    """Pressure probes on the floor of still water, averaged along the floor and over
    SETTLED, read rho0 g H within 1 %. The probe carries each row's pressure down to the
    face with its hydrostatic part (Adami et al. 2012, eq. 27), so an exactly hydrostatic
    field reads rho0 g H, and the reading is the fluid's own error near the floor.
    Measured: WCSPH +0.39 %, PCISPH +0.52 %, the probes along the floor within 0.1 % of
    rho0 g H of each other. (The plain average reads about rho0 g (H - r) on the exact
    field, -2.7 % at 6r; with the cubic spline at 4r the field itself is about 2 % high
    near the floor.)"""
    sim, _, mean = still
    floor = mean[_kind(sim, "F")] / (RHO0 * G * DEPTH)
    error = floor.mean() - 1
    assert abs(error) < 0.01, f"{sim.solver_name}: floor probes {100 * error:+.2f} % from rho0 g H"
    assert np.ptp(floor) < 0.003, f"{sim.solver_name}: floor probes spread {100 * np.ptp(floor):.2f} %"


def test_mid_depth_probes_read_the_hydrostatic_pressure(still):
    """Away from walls the kernel is whole: the carried term averages to nothing in a
    linear field, and the probes at y = H / 2 read rho0 g (H - y) within 1 % (measured,
    averaged along x and over [1.0, 1.5] s: WCSPH +0.14 %, PCISPH +0.24 %)."""
    sim, _, mean = still
    mid = mean[_kind(sim, "M")]
    error = mid.mean() / (RHO0 * G * (DEPTH - MID)) - 1
    assert abs(error) < 0.01, f"{sim.solver_name}: mid-depth probes {100 * error:+.2f} % from rho0 g (H - y)"


def test_height_probes_read_the_depth(still):
    """Every height probe reads H within a particle radius, averaged over [1.0, 1.5] s and
    at the last step (measured: 0.497-0.498 m for H = 0.5 m; the settled layer is about
    0.5 % compressed)."""
    sim, probes, mean = still
    r = sim.scene.particles.radius
    k = _kind(sim, "H")
    assert np.all(np.abs(mean[k] - DEPTH) < r), mean[k]
    assert np.all(np.abs(probes.sample()[k] - DEPTH) < r)


# --- scene errors ----------------------------------------------------------------------
def _probe(**kw):
    return {"name": "P1", "kind": "pressure", "position": [0.5, 0.0], **kw}


BAD = [  # [[probe]] tables, the text the one line must contain
    ([_probe(position=[1.5, 0.2])], "probe[0].position: 1.5 on axis 0 is outside the tank [0, 1.0]"),
    ([_probe(position=[0.5, -0.01])], "probe[0].position: -0.01 on axis 1 is outside the tank"),
    ([_probe(), _probe(kind="height")], "probe[1].name: duplicate probe name 'P1'"),
    ([_probe(kind="velocity")], "probe[0].kind: 'velocity' is not one of pressure, height"),
    ([_probe(position=[0.5, 0.0, 0.1])], "probe[0].position: expected 2 components (dim = 2), got 3"),
    ([_probe(position="floor")], "probe[0].position: expected a list of 2 numbers"),
    ([{"name": "P1", "kind": "height"}], "probe[0]: missing position"),
    ([_probe(name="a,b")], "probe[0].name: 'a,b' cannot name a probes.csv column"),
    ([_probe(name="t")], "probe[0].name: 't' cannot name a probes.csv column"),
    ([_probe(name="P\x001")], "probe[0].name: 'P\\x001' cannot name a probes.csv column"),
    ([_probe(name="P\t1")], "probe[0].name: 'P\\t1' cannot name a probes.csv column"),
    ([_probe(colour="red")], "probe[0].colour: unknown key"),
    (_probe(), "probe: use one or more [[probe]] tables"),
]


@pytest.mark.parametrize("probes,expected", BAD, ids=[e.split(":")[0] + str(i) for i, (_, e) in enumerate(BAD)])
def test_bad_probes_are_one_line_scene_errors(probes, expected):
    data = {"dim": 2, "tank": {"size": [1.0, 0.8]}, "block": [{"min": [0.0, 0.0], "max": [1.0, 0.5]}]}
    with pytest.raises(SceneError) as exc:
        parse_scene({**data, "probe": probes}, "bad", "bad.toml")
    msg = str(exc.value)
    assert msg.startswith("bad.toml: ") and expected in msg and "\n" not in msg, msg


def test_bad_probe_dt_and_a_bad_probe_file_are_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "init_taichi", lambda *a, **k: pytest.fail("Taichi started on bad input"))
    monkeypatch.setattr(memory, "available_host_bytes", lambda: 16 * memory.GiB)
    bad = tmp_path / "bad.toml"
    bad.write_text('dim = 2\n[[probe]]\nname = "P1"\nkind = "pressure"\nposition = [9.0, 0.0]\n')
    for argv, expected in (
        ([str(bad)], "probe[0].position: 9.0 on axis 0 is outside the tank [0, 2.0]"),
        (["dam_break_2d", "--set", "output.probe_dt=0"], "--set output.probe_dt: must be > 0, got 0"),
        (
            ["dam_break_buchner", "--set", "output.probe_pressure=raw"],
            "--set output.probe_pressure: 'raw' is not one of carried, shepard",
        ),
    ):
        assert cli.main([*argv, "--headless"]) == cli.EXIT_INPUT
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expected in err, err


def test_a_scene_without_probes_keeps_its_data_and_writes_no_file(tmp_path):
    """Its checkpoints and run identity stay those of versions before probes; a fresh run
    removes an earlier run's probes.csv from its folder (--force), a resume leaves it. A
    scene with probes round-trips through checkpoints and summary.json's scene_parameters."""
    scene = load_scene("dam_break_2d")
    data = scene_to_data(scene)
    assert "probe" not in data and "probe_dt" not in data["output"] and "probe_pressure" not in data["output"]
    assert parse_scene(data, scene.name, "x") == scene
    probed = _still_water_with_probes()
    again = parse_scene(
        scene_to_data(probed), probed.name, "x", {"output.probe_dt": 0.004, "output.probe_pressure": "shepard"}
    )
    assert again.probes == probed.probes and again.output.probe_dt == 0.004
    assert again.output.probe_pressure == "shepard"
    from taichi_sph.viewer.session import scene_from_parameters  # how `view` reads summary.json

    assert scene_from_parameters(json.loads(json.dumps(dataclasses.asdict(probed))), probed.name) == probed
    stale = tmp_path / PROBES_FILE
    stale.write_text("t,P1\n0.0,1.0\n")
    run = SimpleNamespace(scene=scene, out=tmp_path)
    assert HeadlessRun.probe_log(run, resumed=True) is None and stale.exists()
    assert HeadlessRun.probe_log(run, resumed=False) is None and not stale.exists()


# --- probes.csv across a resume ----------------------------------------------------------
PROBE_DT = 0.002  # s; steps are at most 1 ms (time.dt_max), so every multiple gets its row
SCENE_PROBES = """
[output]
probe_dt = 0.002

[[probe]]
name = "P1"
kind = "pressure"
position = [0.0, 0.1]   # on the wall behind the column

[[probe]]
name = "H1"
kind = "height"
position = [0.25, 0.5]
"""


def _python(args):
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON"}
    cmd = [sys.executable, "-m", "taichi_sph", *map(str, args), "--headless", "--no-progress"]
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    return r


def test_probes_csv_continues_across_a_resume_without_gaps_or_duplicates(tmp_path):
    """A run resumed from a checkpoint older than its last rows (as after a kill), with a
    row cut short at the end of the file, writes the same probes.csv as a run that was
    never stopped: the rows after the checkpoint's time are dropped, then recomputed."""
    scene = tmp_path / "dam_break_probes.toml"
    scene.write_text((SCENES_DIR / "dam_break_2d.toml").read_text() + SCENE_PROBES)
    tiny = [scene, "--set", "particles.radius=0.02"]
    reference, run = tmp_path / "reference", tmp_path / "run"
    _python([*tiny, "--sim-time", "0.2", "--out", reference])
    _python([*tiny, "--sim-time", "0.1", "--checkpoint-every", "0.05", "--out", run])
    shutil.copy(run / "checkpoint.npz", tmp_path / "at_0.1.npz")
    _python(["--resume", run, "--sim-time", "0.15"])
    rows_then = (run / PROBES_FILE).read_text().splitlines()
    shutil.copy(tmp_path / "at_0.1.npz", run / "checkpoint.npz")  # the rows to 0.15 s now outrun it
    with open(run / PROBES_FILE, "a") as f:
        f.write("0.1512,30")  # a row cut short by a kill
    _python(["--resume", run, "--sim-time", "0.2"])

    text = (run / PROBES_FILE).read_text()
    assert text == (reference / PROBES_FILE).read_text()
    lines = text.splitlines()
    assert lines[0] == "t,P1,H1" and float(rows_then[-1].split(",")[0]) >= 0.15
    t = np.array([float(line.split(",")[0]) for line in lines[1:]])
    assert t[0] == 0.0 and t[-1] >= 0.2 and np.all(np.diff(t) > 0)  # no duplicate, in order
    slots = [math.floor((ti + 1e-12) / PROBE_DT) for ti in t]
    assert slots == list(range(len(t)))  # a row for every multiple of probe_dt: no gap
    values = np.array([[float(c) for c in line.split(",")[1:]] for line in lines[1:]])
    assert values[0, 1] == pytest.approx(1.0, abs=0.02) and values[-1, 0] > 0  # the column's top, wall pressure
    summary = json.loads((run / "summary.json").read_text())
    assert [{k: p[k] for k in ("name", "kind", "position")} for p in summary["probes"]] == [
        {"name": "P1", "kind": "pressure", "position": [0.0, 0.1]},
        {"name": "H1", "kind": "height", "position": [0.25, 0.5]},
    ]
    assert summary["probes_file"] == PROBES_FILE and summary["status"] == "ok"
