"""The viewer: colour mapping and camera framing in process; screenshots through the CLI
in a subprocess (GGUI offscreen needs Vulkan, e.g. Mesa's llvmpipe: the image tests skip,
saying so, only where Vulkan is missing)."""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import taichi as ti
from helpers import skip_without_vulkan

from taichi_sph.args import parse_size
from taichi_sph.cli import COLOR_QUANTITIES
from taichi_sph.viewer.camera import FreeCamera
from taichi_sph.viewer.colors import QUANTITIES, ColorMap, colormap_table
from taichi_sph.viewer.render import BACKGROUND, COLORBAR

ROOT = Path(__file__).resolve().parent.parent
VULKAN_MISSING = "needs Vulkan"


def run_cli(*args, **env_extra) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(TI_SKIP_VERSION_CHECK="ON", PYTHONPATH=str(ROOT), **env_extra)
    cmd = [sys.executable, "-m", "taichi_sph", *map(str, args)]
    return subprocess.run(cmd, check=False, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def require_image(proc: subprocess.CompletedProcess, path: Path) -> np.ndarray:
    if proc.returncode == 2 and VULKAN_MISSING in proc.stderr:
        skip_without_vulkan(proc.stderr.strip())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    import matplotlib.image

    return matplotlib.image.imread(path)[..., :3]


def scene_pixels(img: np.ndarray, panel_width_px: int = 380, panel_height_px: int = 430) -> np.ndarray:
    """The pixels outside the panel (top left) and left of the colour bar."""
    h, w, _ = img.shape
    keep = np.ones((h, w), bool)
    keep[:panel_height_px, :panel_width_px] = False
    keep[:, int(COLORBAR[0] * w) - 2 :] = False
    return img[keep]


def test_colour_map_sends_min_and_max_to_the_ends(taichi_cpu):
    cmap = ColorMap("viridis")
    values = np.array([3.0, -1.5, 0.25, 7.0, 2.0], np.float32)
    q, colors = ti.field(ti.f32, len(values)), ti.Vector.field(3, ti.f32, len(values))
    q.from_numpy(values)
    cmap.apply(q, colors, len(values), float(values.min()), float(values.max()))
    out, table = colors.to_numpy(), colormap_table("viridis")
    np.testing.assert_allclose(out[values.argmin()], table[0])
    np.testing.assert_allclose(out[values.argmax()], table[-1])
    assert not np.allclose(out[2], table[0]) and not np.allclose(out[2], table[-1])


def test_quantity_range_is_min_and_max_of_speed(taichi_cpu):
    cmap, n = ColorMap(), 6
    v_np = np.random.default_rng(1).normal(size=(n, 2)).astype(np.float32)
    x, v = ti.Vector.field(2, ti.f32, n), ti.Vector.field(2, ti.f32, n)
    rho, p, q = ti.field(ti.f32, n), ti.field(ti.f32, n), ti.field(ti.f32, n)
    v.from_numpy(v_np)
    lo, hi = cmap.evaluate("speed", x, v, rho, p, q, n, 1000.0, 1)
    speed = np.linalg.norm(v_np, axis=1)
    assert lo == pytest.approx(speed.min(), rel=1e-5) and hi == pytest.approx(speed.max(), rel=1e-5)
    assert tuple(QUANTITIES) == COLOR_QUANTITIES


@pytest.mark.parametrize("size, up", [((2.0, 1.2), 1), ((2.0, 1.2, 0.5), 2)])
def test_start_pose_frames_the_whole_tank_right_of_the_panel(size, up):
    cam = FreeCamera(size, up, 16 / 9, x_range=(-0.4, 0.9))
    front, right, upv = cam.basis()
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    corners *= np.pad(size, (0, 3 - len(size)))
    q = corners - cam.position
    t = math.tan(math.radians(cam.fov / 2))
    z = q @ front
    x_ndc, y_ndc = (q @ right) / (t * 16 / 9 * z), (q @ upv) / (t * z)
    assert (z > 0).all() and -0.4 <= x_ndc.min() and x_ndc.max() <= 0.9 and np.abs(y_ndc).max() <= 1.0
    home = cam.position.copy()
    cam.look(0.2, 0.1)
    cam.move(1.0, 0.0, 0.0, 0.5)
    cam.zoom(0.5)
    assert not np.allclose(cam.position, home) and cam.fov == pytest.approx(22.5)
    cam.reset()
    np.testing.assert_allclose(cam.position, home)


def test_size_flag_is_checked():
    assert parse_size("640x360") == (640, 360)
    for bad in ("640", "0x10", "axb", "99999x10"):
        with pytest.raises(Exception, match="WIDTHxHEIGHT"):
            parse_size(bad)


def test_missing_vulkan_is_one_line_with_the_fix():
    proc = run_cli("dam_break_2d", "--screenshot", "never.png", VK_ICD_FILENAMES="/nonexistent/icd.json")
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and VULKAN_MISSING in lines[0], proc.stderr
    assert "apt-get install mesa-vulkan-drivers libvulkan1" in lines[0] and "--headless" in lines[0]
    assert not (ROOT / "never.png").exists()


def test_screenshot_of_dam_break_shows_the_fluid(tmp_path):
    png = tmp_path / "dam_break.png"
    proc = run_cli(
        "dam_break", "--set", "particles.radius=0.02", "--sim-time", "0.05", "--screenshot", png, "--size", "640x360"
    )
    img = require_image(proc, png)
    assert img.shape == (360, 640, 3)
    px = scene_pixels(img)
    saturation = px.max(axis=1) - px.min(axis=1)
    fluid = px[saturation > 0.12]
    share = len(fluid) / len(px)
    assert 0.03 < share < 0.6, f"fluid covers {100 * share:.1f} % of the scene area"
    assert len(np.unique((fluid * 15).round(), axis=0)) >= 20, "the fluid should show a range of colours"
    background = np.all(np.abs(px - np.array(BACKGROUND)) < 0.02, axis=1).mean()
    assert background > 0.3, "most of the scene area should be background"


def test_headless_run_then_replay_reads_every_frame(tmp_path, taichi_cpu):
    run_dir = tmp_path / "run"
    probe = (
        "import sys; from taichi_sph.cli import main; "
        f"code = main(['dam_break_2d', '--headless', '--no-progress', '--set', 'particles.radius=0.02', "
        f"'--sim-time', '0.1', '--frame-dt', '0.025', '--out', {str(run_dir)!r}]); "
        "print('viewer imported:', 'taichi_sph.viewer' in sys.modules); sys.exit(code)"
    )
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", probe], check=False, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "viewer imported: False" in proc.stdout

    from taichi_sph.viewer.session import ReplaySession, load_run

    run = load_run(run_dir)
    session = ReplaySession(run)
    session.make_renderer()
    times = []
    for k in range(len(run.frames)):
        session.index = k
        _, t = session.current()
        lo, hi = session.renderer.set_fluid(*(getattr(session.fields, a) for a in ("x", "v", "rho", "p")), "speed")
        assert lo <= hi
        times.append(t)
    assert len(times) == len(list((run_dir / "frames").glob("*.npz"))) == 5
    np.testing.assert_allclose(times, [0.0, 0.025, 0.05, 0.075, 0.1], atol=1e-3)

    png = tmp_path / "replay.png"
    img = require_image(run_cli("view", run_dir, "--screenshot", png, "--size", "480x270", "--frame", "2"), png)
    assert img.shape == (270, 480, 3)
