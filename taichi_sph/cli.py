"""``python -m taichi_sph SCENE``: argument parsing, the only ``ti.init``, display
detection, progress bar, outputs and exit codes.

Exit codes: 0 ok, 1 unexpected error, 2 bad input (scene, flag, resources), 3 the solver
diverged, 130 interrupted (Ctrl-C; 143 for SIGTERM). Everything a run needs is checked
before Taichi starts; every failure is one line on stderr (a traceback only with --debug).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from .args import EXIT_ERROR, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, InputError, Parser, number, parse_size
from .backend import ARCHES, display_available, init_taichi, resolve_arch
from .memory import ResourceError, check_resources
from .runner import HeadlessRun
from .scene import Scene, SceneError, list_scenes, load_scene, parse_override, parse_scene

COLOR_QUANTITIES = ("speed", "density_error", "pressure", "height")  # taichi_sph.viewer.colors.QUANTITIES
SUBCOMMANDS = {"bench": "taichi_sph.bench.command", "view": "taichi_sph.viewer.window"}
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


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="taichi_sph",
        description="SPH fluid simulation (WCSPH, PCISPH) on Taichi. "
        "Subcommands: 'bench' (validation and speed), 'view RUN_DIR' (replay a run). "
        "Exit codes: 0 ok, 1 internal error, 2 bad input, 3 diverged, 130 interrupted.",
    )
    positive = number()
    p.add_argument("scene", nargs="?", help="scene name in scenes/ or a path to a .toml file")
    p.add_argument("--list", action="store_true", help="list the shipped scenes and exit")
    p.add_argument("--solver", choices=("wcsph", "pcisph"), help="pressure solver (default: the scene's)")
    p.add_argument("--particle-radius", type=positive, metavar="M", help="particle radius r in m (spacing 2r)")
    p.add_argument("--sim-time", type=positive, metavar="S", help="simulated seconds to run")
    p.add_argument("--dt", type=positive, metavar="S", help="fixed time step in s (default: adaptive CFL)")
    p.add_argument("--cfl", type=number(high=1.0), help="CFL number in (0, 1] multiplying every time-step bound")
    p.add_argument("--tolerance", type=positive, metavar="PCT", help="PCISPH density error tolerance in %%")
    p.add_argument("--frame-dt", type=positive, metavar="S", help="simulated seconds between frames")
    p.add_argument("--format", choices=("npz", "ply", "vtk"), help="frame file format (default npz)")
    p.add_argument("--arch", default="auto", choices=ARCHES, help="Taichi backend (auto: cuda if present, else cpu)")
    p.add_argument("--f64", action="store_true", help="double precision fields (default f32)")
    p.add_argument("--headless", action="store_true", help="never open a window")
    p.add_argument("--screenshot", metavar="PATH", help="run to --sim-time, render one frame offscreen to PATH (PNG)")
    p.add_argument("--size", type=parse_size, metavar="WxH", help="viewer window / screenshot size (default 1280x720)")
    p.add_argument("--color", choices=COLOR_QUANTITIES, help="quantity the viewer colours by (default speed)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output folder (default runs/<scene>-<timestamp>)")
    p.add_argument("--force", action="store_true", help="write into an existing non-empty --out folder")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a scene value")
    p.add_argument("--max-particles", type=number(int), metavar="N", help="refuse scenes with more particles")
    p.add_argument(
        "--checkpoint-every", type=positive, metavar="S", help="write DIR/checkpoint.npz every S simulated seconds"
    )
    p.add_argument("--resume", type=Path, metavar="DIR", help="continue the run in DIR from its checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--debug", action="store_true", help="show Python tracebacks")
    return p


def scene_from_args(args) -> Scene:
    overrides, labels = {}, {}
    for text in args.set:
        key, value = parse_override(text)
        overrides[key], labels[key] = value, f"--set {key}"
    for flag, key in FLAG_KEYS.items():
        value = getattr(args, flag, None)
        if value is not None:
            overrides[key], labels[key] = value, f"--{flag.replace('_', '-')}"
    return load_scene(args.scene, overrides, labels)


def out_dir_for(args, scene) -> Path:
    """The run folder; refuses an existing non-empty one without --force."""
    out = args.out or Path("runs") / f"{scene.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise InputError(
            f"--out {out}: folder exists and is not empty (use --force to write into it, --resume to continue)"
        )
    return out


def make_dir(out: Path) -> Path:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    return out


# --- resume -------------------------------------------------------------------------
RESUME_KEEPS = ("sim_time", "checkpoint_every", "arch", "headless", "no_progress", "debug", "max_particles", "resume")


def resume_plan(args) -> tuple[Scene, dict]:
    """The saved scene and checkpoint record of ``--resume DIR``; refuses flags that
    would change the run (only the end time, checkpoint period and backend may)."""
    from .checkpoint import CHECKPOINT, CheckpointError, read_meta

    given = [
        f"--{k.replace('_', '-')}"
        for k, v in vars(args).items()
        if k not in RESUME_KEEPS and v not in (None, False, [])
    ]
    given = [g if g != "--scene" else f"scene {args.scene}" for g in given]
    if given:
        raise InputError(
            f"--resume: {', '.join(given)} cannot change a saved run "
            "(allowed: --sim-time, --checkpoint-every, --arch, --max-particles, --headless, --no-progress, --debug)"
        )
    if not args.resume.is_dir():
        raise InputError(f"--resume {args.resume}: no such run folder")
    try:
        meta = read_meta(args.resume / CHECKPOINT)
    except CheckpointError as exc:
        raise InputError(f"--resume {args.resume}: {exc}") from None
    scene = parse_scene(meta["scene"], meta["run"]["scene_name"], str(args.resume / CHECKPOINT))
    until = args.sim_time or meta["run"]["sim_time"]
    if until <= meta["t"] + 1e-12:
        raise InputError(
            f"--resume {args.resume}: the run is already at t = {meta['t']:.6g} s; pass --sim-time beyond it"
        )
    scene = dataclasses.replace(scene, time=dataclasses.replace(scene.time, sim_time=until))
    return scene, meta


def run_headless(sim, scene, out: Path, progress: bool, arch: str, checkpoint_every=None, run=None) -> int:
    """Step to scene.time.sim_time writing frames, checkpoints and summary.json (runner.py)."""
    return HeadlessRun(sim, scene, out, arch, checkpoint_every, run, progress)()


# --- entry point ----------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    """Every failure ends here as one line on stderr: exit 2 for bad input, 1 for an
    unexpected error (the traceback only with --debug)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        if argv and argv[0] in SUBCOMMANDS:
            import importlib

            return importlib.import_module(SUBCOMMANDS[argv[0]]).main(argv[1:])
        return _main(build_parser().parse_args(argv))
    except (SceneError, InputError, ResourceError) as exc:
        if debug:
            raise
        print(f"taichi_sph: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:  # before the run installed its handler (e.g. while Taichi starts)
        if debug:
            raise
        print("taichi_sph: interrupted before the run started; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if debug:
            raise
        print(
            f"taichi_sph: error: unexpected {type(exc).__name__}: {_one_line(exc)} (--debug shows the traceback)",
            file=sys.stderr,
        )
        return EXIT_ERROR


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _main(args) -> int:
    if args.list:
        for name, desc in list_scenes().items():
            print(f"{name:18s} {desc}")
        return EXIT_OK
    if args.resume:
        scene, resumed = resume_plan(args)
        out, f64 = args.resume, resumed["run"].get("f64", False)
    else:
        if not args.scene:
            raise InputError("no scene given (try --list)")
        scene, resumed, f64 = scene_from_args(args), None, args.f64
        out = out_dir_for(args, scene)
    arch = resolve_arch(args.arch)
    check_resources(scene, scene.solver, f64, arch, args.max_particles, out)
    window = not args.headless and display_available() and not (args.resume or args.checkpoint_every)
    if not (window or args.screenshot):
        make_dir(out)
    arch = init_taichi(arch, f64, args.debug)
    from .simulation import Simulation

    sim = Simulation.from_scene(scene)
    if resumed:
        _restore(sim, out)
    if args.screenshot:
        from .viewer.window import screenshot

        return screenshot(sim, scene, args)
    if window:
        from .viewer.window import run_window

        return run_window(sim, scene, args)
    run = resumed["run"] if resumed else {"f64": f64}
    return run_headless(sim, scene, out, not args.no_progress, arch, args.checkpoint_every, run)


def _restore(sim, out: Path) -> None:
    from .checkpoint import CHECKPOINT, CheckpointError, load_checkpoint

    try:
        sim.load_state_dict(load_checkpoint(out / CHECKPOINT))
    except (CheckpointError, ValueError) as exc:
        raise InputError(f"--resume {out}: {_one_line(exc)}") from None
