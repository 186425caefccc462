"""``python -m taichi_sph SCENE``: argument parsing, the only ``ti.init``, display
detection, progress bar, outputs and exit codes.

Exit codes: 0 ok, 2 bad input (scene or flag), 3 the solver diverged, 130 interrupted.
"""

from __future__ import annotations

import argparse
import ctypes.util
import dataclasses
import os
import sys
import time
from pathlib import Path

from . import __version__
from .scene import SceneError, list_scenes, load_scene, parse_override

EXIT_OK, EXIT_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 2, 3, 130
ARCHES = ("auto", "cpu", "gpu", "cuda", "vulkan")
COLOR_QUANTITIES = ("speed", "density_error", "pressure", "height")  # taichi_sph.colormap.QUANTITIES
SUBCOMMANDS = {"bench": "taichi_sph.bench", "view": "taichi_sph.viewer"}
FLAG_KEYS = {  # CLI flag -> scene key it overrides
    "solver": "solver",
    "particle_radius": "particles.radius",
    "sim_time": "time.sim_time",
    "dt": "time.dt",
    "cfl": "time.cfl",
    "frame_dt": "time.frame_dt",
    "tolerance": "pcisph.tolerance",
    "format": "output.format",
}


class InputError(ValueError):
    """A bad flag: reported in one line, exit code 2."""


def parse_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` in pixels, each in [16, 8192]."""
    w, sep, h = text.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit() and 16 <= int(w) <= 8192 and 16 <= int(h) <= 8192):
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT in pixels (16 to 8192), e.g. 1280x720")
    return int(w), int(h)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="taichi_sph",
        description="SPH fluid simulation (WCSPH, PCISPH) on Taichi. "
        "Subcommands: 'bench' (validation and speed), 'view RUN_DIR' (replay a run).",
    )
    p.add_argument("scene", nargs="?", help="scene name in scenes/ or a path to a .toml file")
    p.add_argument("--list", action="store_true", help="list the shipped scenes and exit")
    p.add_argument("--solver", choices=("wcsph", "pcisph"), help="pressure solver (default: the scene's)")
    p.add_argument("--particle-radius", type=float, metavar="M", help="particle radius r in m (spacing 2r)")
    p.add_argument("--sim-time", type=float, metavar="S", help="simulated seconds to run")
    p.add_argument("--dt", type=float, metavar="S", help="fixed time step in s (default: adaptive CFL)")
    p.add_argument("--cfl", type=float, help="CFL number in (0, 1] multiplying every time-step bound")
    p.add_argument("--tolerance", type=float, metavar="PCT", help="PCISPH density error tolerance in %%")
    p.add_argument("--frame-dt", type=float, metavar="S", help="simulated seconds between frames")
    p.add_argument("--format", choices=("npz", "ply", "vtk"), help="frame file format (default npz)")
    p.add_argument("--arch", default="auto", help=f"Taichi backend: {'|'.join(ARCHES)} (auto: cuda if present, else cpu)")
    p.add_argument("--f64", action="store_true", help="double precision fields (default f32)")
    p.add_argument("--headless", action="store_true", help="never open a window")
    p.add_argument("--screenshot", metavar="PATH", help="run to --sim-time, render one frame offscreen to PATH (PNG)")
    p.add_argument("--size", type=parse_size, metavar="WxH", help="viewer window / screenshot size (default 1280x720)")
    p.add_argument("--color", choices=COLOR_QUANTITIES, help="quantity the viewer colours by (default speed)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output folder (default runs/<scene>-<timestamp>)")
    p.add_argument("--force", action="store_true", help="write into an existing non-empty --out folder")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a scene value")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--debug", action="store_true", help="show Python tracebacks")
    return p


def scene_from_args(args) -> "Scene":  # noqa: F821
    overrides = dict(parse_override(s) for s in args.set)
    for flag, key in FLAG_KEYS.items():
        value = getattr(args, flag, None)
        if value is not None:
            overrides[key] = value
    return load_scene(args.scene, overrides)


def cuda_available() -> bool:
    return ctypes.util.find_library("cuda") is not None or Path("/usr/lib/x86_64-linux-gnu/libcuda.so.1").exists()


def resolve_arch(name: str) -> str:
    if name not in ARCHES:
        raise InputError(f"--arch {name}: unknown backend (allowed: {', '.join(ARCHES)})")
    if name in ("auto", "gpu"):
        return "cuda" if cuda_available() else "cpu"
    return name


def init_taichi(arch: str, f64: bool = False, debug: bool = False) -> str:
    """The only ti.init of the package; returns the arch Taichi actually runs on."""
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    import taichi as ti

    ti_arch = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}[arch]
    ti.init(
        arch=ti_arch,
        default_fp=ti.f64 if f64 else ti.f32,
        offline_cache=True,
        log_level=ti.WARN if not debug else ti.INFO,
    )
    actual = ti.lang.impl.current_cfg().arch
    return {ti.cpu: "cpu", ti.x64: "cpu", ti.cuda: "cuda", ti.vulkan: "vulkan"}.get(actual, str(actual))


def display_available() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def prepare_out_dir(args, scene) -> Path:
    out = args.out or Path("runs") / f"{scene.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise InputError(f"--out {out}: folder exists and is not empty (use --force to write into it)")
    out.mkdir(parents=True, exist_ok=True)
    return out


def run_headless(sim, scene, out: Path, progress: bool, arch: str) -> int:
    from .io import FrameWriter, write_json
    from .solver import Diverged

    writer = FrameWriter(out, scene.output.format)
    bar = _progress_bar(scene.time.sim_time) if progress else None

    def on_step(s):
        if bar is not None and (s.metrics.steps % 20 == 0):
            _update_bar(bar, s)

    def finish(status: str, **extra) -> dict:
        summary = {**sim.summary(), "status": status, **extra}
        summary.update(taichi_arch=arch, version=__version__, scene_parameters=dataclasses.asdict(scene))
        write_json(out / "summary.json", summary)
        return summary

    code = EXIT_OK
    try:
        sim.run(scene.time.sim_time, on_frame=writer, on_step=on_step)
        finish("ok")
    except Diverged as exc:
        writer(sim)  # the state that failed the check, for diagnosis; earlier frames are intact
        finish("diverged", reason=str(exc), diverged_at={"step": sim.metrics.steps, "t": sim.t})
        print(f"taichi_sph: diverged at {exc}", file=sys.stderr)
        code = EXIT_DIVERGED
    except KeyboardInterrupt:
        finish("interrupted")
        print(f"taichi_sph: interrupted at t = {sim.t:.4g} s; summary written", file=sys.stderr)
        code = EXIT_INTERRUPTED
    finally:
        if bar is not None:
            _update_bar(bar, sim)
            bar.close()
    m = sim.summary()
    print(
        f"{scene.name} [{sim.solver_name}, {sim.state.n_fluid} fluid + {sim.state.n_boundary} boundary particles]: "
        f"{m['steps']} steps to t = {m['sim_time']:.4g} s in {m['wall_s']:.1f} s "
        f"({m['steps_per_s']:.0f} steps/s, {m['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s), "
        f"density error {m['density_error_avg_pct']:.3f} % mean, {m['density_error_max_pct']:.2f} % max -> {out}"
    )
    return code


def _progress_bar(total: float):
    from tqdm import tqdm

    return tqdm(total=total, unit="s", unit_scale=False, mininterval=1.0, bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s sim [{elapsed}<{remaining}{postfix}]")


def _update_bar(bar, sim) -> None:
    bar.n = min(sim.t, bar.total)
    m, last = sim.metrics, sim.metrics.last
    post = {"steps/s": f"{m.steps / m.wall_s:.0f}" if m.wall_s else "-"}
    if last is not None:
        post["rho err"] = f"{100 * last.density_error_avg:.2f}%"
    if sim.solver_name == "pcisph" and m.steps:
        post["iter"] = f"{m.iterations_sum / m.steps:.1f}"
        post["nonconv"] = f"{100 * m.nonconverged / m.steps:.0f}%"
    bar.set_postfix(post, refresh=True)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        import importlib

        return importlib.import_module(SUBCOMMANDS[argv[0]]).main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return _main(args)
    except (SceneError, InputError) as exc:
        if args.debug:
            raise
        print(f"taichi_sph: error: {exc}", file=sys.stderr)
        return EXIT_INPUT


def _main(args) -> int:
    if args.list:
        for name, desc in list_scenes().items():
            print(f"{name:18s} {desc}")
        return EXIT_OK
    if not args.scene:
        raise InputError("no scene given (try --list)")
    scene = scene_from_args(args)
    arch = resolve_arch(args.arch)
    window = not args.headless and display_available()
    out = None if (window or args.screenshot) else prepare_out_dir(args, scene)
    arch = init_taichi(arch, args.f64, args.debug)
    from .simulation import Simulation

    sim = Simulation.from_scene(scene)
    if args.screenshot:
        from .viewer import screenshot

        return screenshot(sim, scene, args)
    if window:
        from .viewer import run_window

        return run_window(sim, scene, args)
    return run_headless(sim, scene, out, not args.no_progress, arch)
