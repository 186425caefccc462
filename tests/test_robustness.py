"""Robustness: bad input gets one line and exit 2 before Taichi starts; the resource
guard matches the real fields; checkpoints restore bit for bit; a SIGKILLed run resumes
to the same frames; Ctrl-C and divergence leave a readable summary; runs repeat exactly.

Subprocess runs compile kernels each (a few seconds with the offline cache warm), so
the end-to-end runs are few and shared through module fixtures.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for

from taichi_sph import cli, memory
from taichi_sph.boundary import make_boundary
from taichi_sph.checkpoint import CheckpointError, load_checkpoint, read_meta, save_checkpoint
from taichi_sph.io import load_frame, read_frames
from taichi_sph.memory import boundary_count, check_resources, estimate, fluid_count
from taichi_sph.particles import GHOST_X, fluid_positions
from taichi_sph.scene import list_scenes, load_scene, parse_scene, scene_to_data
from taichi_sph.simulation import Simulation, _walk

ROOT = Path(__file__).resolve().parent.parent
TINY = ["dam_break_2d", "--headless", "--no-progress", "--set", "particles.radius=0.02"]
WALL_CLOCK = {"wall_s", "first_step_s", "steps_per_s", "particle_steps_per_s", "resumed"}
SUMMARY_KEYS = [
    *("scene", "solver", "dim", "fluid_particles", "boundary_particles", "particle_radius", "support_radius"),
    *("steps", "sim_time", "wall_s", "steps_per_s", "particle_steps_per_s", "dt_min", "dt_max"),
    *("density_error_avg_pct", "density_error_max_pct", "status", "taichi_arch", "version", "front"),
]


# --- bad input: one line, exit 2, Taichi never started ---------------------------------
def _files(tmp: Path) -> dict:
    files = {
        "syntax": "dim = = 2\n",
        "unknown": "dim = 2\n[particles]\nradiuss = 0.01\n",
        "type": 'dim = 2\n[time]\ncfl = "fast"\n',
        "rho0": "dim = 2\n[physics]\nrest_density = 0\n",
        "outside": "dim = 2\n[[block]]\nmin = [0.0, 0.0]\nmax = [3.0, 0.5]\n",
        "vec2in3d": "dim = 3\n[tank]\nsize = [1.0, 1.0, 1.0]\n[[block]]\nmin = [0.0, 0.0]\nmax = [0.5, 0.5]\n",
    }
    for name, text in files.items():
        (tmp / f"{name}.toml").write_text(text)
    (tmp / "full").mkdir()
    (tmp / "full" / "x").write_text("")
    (tmp / "run").mkdir()
    (tmp / "run" / "checkpoint.npz").write_bytes(b"not a zip file")
    return files


BAD = [  # argv with {tmp} for the test folder, text the one line must contain
    (["no_such_scene"], "no such scene file"),
    (["{tmp}/missing.toml"], "no such scene file"),
    (["{tmp}/syntax.toml"], "TOML syntax error"),
    (["{tmp}/unknown.toml"], "particles.radiuss: unknown key"),
    (["{tmp}/type.toml"], "time.cfl: expected a number, got 'fast'"),
    (["{tmp}/rho0.toml"], "physics.rest_density: must be > 0"),
    (["{tmp}/outside.toml"], "block[0]: [0.0, 3.0] on axis 0 is outside the tank"),
    (["{tmp}/vec2in3d.toml"], "block[0].min: expected 3 components (dim = 3), got 2"),
    (["dam_break_2d", "--set", "particles.radius=1e-5"], "of host memory"),
    (["dam_break_2d", "--max-particles", "1000"], "exceed --max-particles 1,000"),
    (["dam_break_2d", "--set", "particles.radiuss=0.01"], "--set particles.radiuss: unknown key 'radiuss'"),
    (["dam_break_2d", "--set", "nosuch.key=1"], "--set nosuch.key: unknown section 'nosuch'"),
    (["dam_break_2d", "--set", "particles.radius=abc"], "--set particles.radius: expected a number, got 'abc'"),
    (["dam_break_2d", "--set", "particles.radius"], "expected section.key=value"),
    (["dam_break_2d", "--set", "tank.size=[0.3, 1.2]"], "--set tank.size: block[0]: [0.0, 0.5] on axis 0"),
    (["dam_break_2d", "--set", "dim=3"], "--set dim: tank.size: expected 3 components"),
    (["dam_break_2d", "--set", "time.dt=-1"], "--set time.dt: must be >= 0"),
    (["dam_break_2d", "--solver", "sph"], "argument --solver: invalid choice: 'sph'"),
    (["dam_break_2d", "--arch", "tpu"], "argument --arch: invalid choice: 'tpu'"),
    (["dam_break_2d", "--sim-time", "-1"], "argument --sim-time: must be > 0, got -1"),
    (["dam_break_2d", "--sim-time", "abc"], "argument --sim-time: expected a number > 0, got 'abc'"),
    (["dam_break_2d", "--cfl", "1.5"], "argument --cfl: must be in (0, 1], got 1.5"),
    (["dam_break_2d", "--frame-dt", "0"], "argument --frame-dt: must be > 0, got 0"),
    (["dam_break_2d", "--tolerance", "nan"], "argument --tolerance: must be > 0, got nan"),
    (["dam_break_2d", "--particle-radius", "5"], "--particle-radius: 5.0 m is too large for a tank"),
    (["dam_break_2d", "--bogus"], "unrecognized arguments: --bogus"),
    (["dam_break_2d", "--out", "{tmp}/full"], "folder exists and is not empty"),
    (["dam_break_2d", "--frame-dt", "1e-9", "--out", "{tmp}/o"], "frames need about"),
    ([], "no scene given"),
    (["--resume", "{tmp}/nope"], "no such run folder"),
    (["--resume", "{tmp}"], "no checkpoint"),
    (["--resume", "{tmp}/run"], "unreadable checkpoint"),
    (["dam_break_2d", "--resume", "{tmp}/run"], "unreadable checkpoint"),  # the flags are compared with it
    (["dam_break_2d", "--resume", "{tmp}/run", "--screenshot", "x.png"], "--screenshot: not with --resume"),
    (
        ["dam_break_2d", "--particle-radius", "0.02", "--set", "particles.radius=nan"],
        "--particle-radius 0.02 and --set particles.radius=nan disagree",
    ),
    (["dam_break", "--particle-radius", "1e-10"], "more than the 2,147,483,648 a Taichi field can index"),
    (["dam_break_2d", "--screenshot", "{tmp}/nodir/s.png"], "folder {tmp}/nodir does not exist or is not writable"),
    (["dam_break_2d", "--screenshot", "{tmp}/s.jpg"], "--screenshot {tmp}/s.jpg: expected a .png path"),
    (["dam_break_2d", "--screenshot", "{tmp}/s.png", "--format", "vtk"], "no run folder: not with --format"),
]


def _argv(args, tmp):
    return [a.replace("{tmp}", str(tmp)) for a in args] + ["--headless"]


@pytest.mark.parametrize("args,expected", BAD, ids=[" ".join(a) or "no-args" for a, _ in BAD])
def test_bad_input_is_one_line_and_exit_2(args, expected, tmp_path, capsys, monkeypatch):
    _files(tmp_path)
    monkeypatch.setattr(cli, "init_taichi", lambda *a, **k: pytest.fail("Taichi started on bad input"))
    monkeypatch.setattr(memory, "available_host_bytes", lambda: 16 * memory.GiB)  # same answer on any machine
    assert cli.main(_argv(args, tmp_path)) == cli.EXIT_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("taichi_sph: error: "), err
    assert expected.replace("{tmp}", str(tmp_path)) in err, err


def test_bad_input_through_the_real_entry_point_has_no_traceback(tmp_path):
    _files(tmp_path)
    for args, expected in (BAD[3], BAD[13], BAD[18], BAD[29]):
        r = _python(_argv(args, tmp_path))
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and expected in r.stderr, r.stderr
        assert "Traceback" not in r.stderr + r.stdout


def test_unexpected_error_is_one_line_and_exit_1(tmp_path, capsys, monkeypatch):
    def boom(scene):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(cli, "init_taichi", lambda *a, **k: "cpu")
    monkeypatch.setattr(Simulation, "from_scene", staticmethod(boom))
    assert cli.main([*TINY, "--out", str(tmp_path / "x")]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert err == "taichi_sph: error: unexpected RuntimeError: boom second line (--debug shows the traceback)\n"
    with pytest.raises(RuntimeError):
        cli.main([*TINY, "--out", str(tmp_path / "y"), "--debug"])


# --- the resource guard matches reality ---------------------------------------------
@pytest.mark.parametrize("name", sorted(list_scenes()))
def test_particle_counts_match_the_lattices(name):
    for overrides in ({}, {"tank.boundary": "planes"}, {"tank.layers": 3}):
        scene = load_scene(name, overrides)
        assert fluid_count(scene) == len(fluid_positions(scene))
        assert boundary_count(scene) == len(make_boundary(scene).positions())


SMALL = {"particles.radius": 0.02}


@pytest.fixture(scope="module", params=["wcsph", "pcisph"])
def small_sims(request, taichi_cpu):
    """Two fresh simulations of one small scene (each instance compiles its kernels)."""
    scene = load_scene("dam_break_2d", SMALL)
    return Simulation(scene, solver=request.param), Simulation(scene, solver=request.param)


def test_field_estimate_covers_every_field(small_sims):
    sim = small_sims[0]
    actual = sum(f.to_numpy().nbytes for f in _walk(sim)[0].values())
    e = estimate(sim.scene, sim.solver_name)
    assert e.n_fluid == sim.state.n_fluid and e.n_boundary == sim.state.n_boundary
    assert actual <= e.field_bytes <= 1.1 * actual, (actual, e.field_bytes)


def test_resource_guard_uses_host_and_device_limits():
    scene = load_scene("dam_break", {})
    e = check_resources(scene, host_bytes=1 << 40)
    with pytest.raises(ValueError, match="host memory"):
        check_resources(scene, host_bytes=e.field_bytes)
    with pytest.raises(ValueError, match="cuda device memory"):
        check_resources(scene, arch="cuda", host_bytes=1 << 40, device_bytes=e.field_bytes)


# --- scenes and checkpoints round-trip exactly ---------------------------------------
def test_scene_round_trip():
    for name in list_scenes():
        scene = load_scene(name)
        assert parse_scene(scene_to_data(scene), scene.name, "x") == scene


def test_checkpoint_restores_bit_for_bit(small_sims, tmp_path):
    a, b = small_sims
    a.run(0.03)
    save_checkpoint(tmp_path, a, {"note": "test"})
    state = load_checkpoint(tmp_path / "checkpoint.npz")
    b.load_state_dict(state)
    a.run(0.06)
    b.run(0.06)
    for name in ("x", "v", "rho", "p"):
        assert np.array_equal(a.state.fluid(name), b.state.fluid(name)), name
    sa, sb = a.summary(), b.summary()
    assert {k: v for k, v in sa.items() if k not in WALL_CLOCK} == {k: v for k, v in sb.items() if k not in WALL_CLOCK}
    state["scene"]["particles"]["radius"] = 0.025
    with pytest.raises(ValueError, match="another scene"):
        b.load_state_dict(state)


@pytest.mark.parametrize("old_format", [1, 2, 3])
def test_older_checkpoint_still_resumes(small_sims, tmp_path, old_format):
    """A checkpoint of the version before step redos (1: warm_start was a bool, no redo),
    before redos for a particle's shift (2) or before the ghost slot (3: fields end at the
    last particle, PCISPH kept its gradients): the resumed run goes on as it would have."""
    a = small_sims[0]
    save_checkpoint(tmp_path, a, {"note": "test"})
    path = tmp_path / "checkpoint.npz"
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    n = a.state.n
    for k in list(arrays):  # what format 4 added
        if (k.startswith("field:state.") or k == "field:solver.x_pred") and len(arrays[k]) == n + 1:
            arrays[k] = arrays[k][:n]
    if a.solver_name == "pcisph":
        arrays["field:solver.grad_scale"] = np.zeros((a.state.n_fluid, a.solver.grid.list_slots), np.float32)
    meta = json.loads(str(arrays["meta"]))
    meta["format"] = old_format
    new_scalars = []
    if old_format < 3:
        del meta["scene"]["pcisph"]["max_shift"]
        new_scalars += ["checks_shift", "max_shift_sq", "last_shift_sq"]  # what format 3 added
    if old_format == 1:
        meta["scene"]["pcisph"]["warm_start"] = False
        del meta["scene"]["pcisph"]["step_retries"]
        new_scalars += ["max_retries", "redone_iterations"]
    for name in new_scalars:
        meta["scalars"].pop("solver." + name, None)  # (WCSPH has none of them)
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(path, **arrays)
    state = load_checkpoint(path)
    scene = parse_scene(state["scene"], "old", str(path))  # what --resume does
    assert scene.pcisph.max_shift == (1.0 if old_format == 3 else 0.0)
    assert scene.pcisph.warm_start == 0.0 and scene.pcisph.step_retries == (0 if old_format == 1 else 3)
    resumed = Simulation(scene, solver=a.solver_name)
    resumed.load_state_dict(state)
    assert resumed.t == a.t and np.array_equal(resumed.state.fluid("x"), a.state.fluid("x"))
    assert resumed.state.m.to_numpy()[n] == 0.0 and np.all(resumed.state.x.to_numpy()[n] == GHOST_X)
    if a.solver_name == "pcisph":  # no redo for a shift before format 3, and none at all before 2
        assert resumed.solver.checks_shift == (old_format == 3)
        assert resumed.solver.max_retries == (0 if old_format == 1 else 3)
    resumed.step()
    assert resumed.t > a.t


@pytest.mark.parametrize("meta", [{"format": 3, "scene": "dam_break_2d"}, {"format": True, "scene": {}}])
def test_checkpoint_without_a_scene_table_or_format_is_refused(tmp_path, meta):
    path = tmp_path / "checkpoint.npz"
    np.savez(path, meta=np.array(json.dumps(meta)))
    with pytest.raises(CheckpointError, match="no scene table|checkpoint format True"):
        load_checkpoint(path)


def test_truncated_checkpoint_is_refused(tmp_path):
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(CheckpointError, match="unreadable checkpoint"):
        load_checkpoint(path)


# --- end to end: smoke, determinism, SIGKILL + resume, Ctrl-C, divergence --------------
def _python(args, **kwargs):
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON"}
    cmd = [sys.executable, "-m", "taichi_sph", *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=False, **kwargs)


def _popen(args):
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON"}
    cmd = [sys.executable, "-m", "taichi_sph", *args]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, proc, timeout: float = 120.0) -> None:
    wait_for(path, proc, timeout)


def _frames(run: Path) -> list[dict]:
    return [load_frame(p) for p in read_frames(run)]


def _same_frames(a: Path, b: Path) -> None:
    fa, fb = _frames(a), _frames(b)
    assert len(fa) == len(fb) > 1
    for x, y in zip(fa, fb):
        for k in ("t", "x", "v", "rho", "p"):
            assert np.array_equal(x[k], y[k]), k


def _summary(run: Path) -> dict:
    return json.loads((run / "summary.json").read_text())


RUN = [*TINY, "--sim-time", "0.2"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "reference"
    r = _python([*RUN, "--out", str(out)])
    assert r.returncode == 0, r.stderr
    return out


def test_cli_smoke_writes_summary_and_npz_frames(reference):
    s = _summary(reference)
    assert [k for k in SUMMARY_KEYS if k not in s] == []
    assert s["status"] == "ok" and s["taichi_arch"] == "cpu" and s["sim_time"] >= 0.2
    frames = _frames(reference)
    assert len(frames) == 21  # t = 0, 0.01, ..., 0.2
    for f in frames:
        assert f["x"].shape == (s["fluid_particles"], 2) and f["x"].dtype == np.float32
        assert f["v"].shape == f["x"].shape and f["rho"].shape == f["p"].shape == (s["fluid_particles"],)
    assert not (reference / "checkpoint.npz").exists()


def test_two_identical_runs_give_identical_frames(reference, tmp_path):
    r = _python([*RUN, "--out", str(tmp_path / "again")])
    assert r.returncode == 0, r.stderr
    _same_frames(reference, tmp_path / "again")


def test_sigkill_then_resume_matches_an_uninterrupted_run(reference, tmp_path):
    out = tmp_path / "killed"
    proc = _popen([*RUN, "--out", str(out), "--checkpoint-every", "0.02"])
    _wait_for(out / "checkpoint.npz", proc)
    time.sleep(0.1)  # past the checkpoint, so frames after it exist and are stale
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL and not (out / "summary.json").exists()
    assert 0 < read_meta(out / "checkpoint.npz")["t"] < 0.2
    r = _python(["--resume", str(out), "--no-progress", "--headless"])
    assert r.returncode == 0, r.stderr
    _same_frames(reference, out)
    s, ref = _summary(out), _summary(reference)
    assert s["resumed"] and s["resumed"][0]["t"] > 0
    assert {k: v for k, v in s.items() if k not in WALL_CLOCK} == {k: v for k, v in ref.items() if k not in WALL_CLOCK}


def test_ctrl_c_writes_summary_and_checkpoint_then_exits_130(tmp_path):
    out = tmp_path / "interrupted"
    proc = _popen([*TINY, "--sim-time", "5", "--out", str(out)])
    _wait_for(out / "frames" / "frame_000003.npz", proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted at t =" in err
    s = _summary(out)
    assert s["status"] == "interrupted" and s["signal"] == "SIGINT" and 0.03 <= s["sim_time"] < 5
    assert (out / "checkpoint.npz").exists()


def test_divergence_writes_summary_and_last_good_frame_then_exits_3(tmp_path):
    out = tmp_path / "diverged"
    r = _python([*TINY, "--sim-time", "0.5", "--dt", "0.002", "--out", str(out)])
    assert r.returncode == 3, r.stderr
    assert r.stderr.count("\n") == 1 and "diverged at step" in r.stderr
    s = _summary(out)
    assert s["status"] == "diverged" and s["reason"] and s["diverged_at"]["step"] == s["steps"]
    good = load_frame(out / "last_good.npz")
    assert float(good["t"]) == s["last_good"]["t"] < s["diverged_at"]["t"]
    assert all(np.all(np.isfinite(f["x"])) for f in _frames(out))
    assert np.array_equal(good["x"], load_frame(read_frames(out)[-1])["x"])


def test_a_resumed_run_that_diverges_before_its_first_frame_points_at_its_checkpoint(tmp_path):
    """Frames at t = 0 and 0.4 s, checkpoints every 10 ms, divergence at t = 0.054 s: the
    run resumed from its last checkpoint diverges again before it writes a frame, and its
    last good state is that checkpoint (exit 3, one line, the summary says so)."""
    out = tmp_path / "resumed"
    args = [*TINY, "--sim-time", "0.5", "--dt", "0.002", "--checkpoint-every", "0.01", "--frame-dt", "0.4"]
    first = _python([*args, "--out", str(out)])
    assert first.returncode == 3, first.stderr
    again = _python([*args, "--resume", str(out)])
    assert again.returncode == 3, again.stderr
    assert again.stderr.count("\n") == 1 and "checkpoint.npz" in again.stderr
    s = _summary(out)
    resumed_t = s["resumed"][-1]["t"]
    assert s["status"] == "diverged" and s["last_good"] == {"t": resumed_t, "file": "checkpoint.npz"}
    assert 0 < resumed_t < s["diverged_at"]["t"]


def test_a_forced_run_drops_an_earlier_runs_state_and_a_tiny_checkpoint_period_keeps_pace(tmp_path, monkeypatch):
    """--force into a folder an earlier run left its checkpoint and divergence files in: the
    new run removes them (a --resume would take that checkpoint for this run's). A period
    far below dt checkpoints once a step: the next checkpoint time jumps past t at once."""
    out = tmp_path / "run"
    out.mkdir()
    for name in ("checkpoint.npz", "last_good.npz", "diverged_state.npz"):
        (out / name).write_bytes(b"an earlier run's")
    monkeypatch.setattr(cli, "init_taichi", lambda *a, **k: "cpu")  # this process's Taichi
    argv = [*TINY, "--sim-time", "0.002", "--checkpoint-every", "1e-12", "--force", "--out", str(out)]
    assert cli.main(argv) == cli.EXIT_OK
    assert not (out / "last_good.npz").exists() and not (out / "diverged_state.npz").exists()
    meta, summary = read_meta(out / "checkpoint.npz"), _summary(out)
    assert summary["status"] == "ok" and meta["t"] == pytest.approx(summary["sim_time"])
