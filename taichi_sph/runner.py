"""A headless run: steps to the end time writing frames, checkpoints and summary.json,
and turns every way a run can end into a status, a file set and an exit code.

- finished: ``status: ok``; a final checkpoint when ``--checkpoint-every`` was given;
- SIGINT/SIGTERM: the current step finishes, then checkpoint + ``status: interrupted``,
  exit 128 + signal. A second signal stops at once: mid-step, or mid-way through that
  checkpoint (whose temp file goes; the previous checkpoint stays); the summary still
  says ``interrupted``, and further signals wait until it is written;
- diverged: ``last_good.npz`` (the last frame written; every step up to it passed the
  health check; a resumed run with no frame yet names its checkpoint instead), ``diverged_state.npz`` (the failing state), ``status: diverged``, exit 3;
- a file that cannot be written (disk full): one line naming it, exit 4 (1 for other
  write errors); the frames and checkpoint already written stay readable;
- anything else: ``status: error`` and the exception goes on to the CLI.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .args import EXIT_DISK_FULL, EXIT_DIVERGED, EXIT_ERROR, EXIT_OK
from .checkpoint import CHECKPOINT, RUN_FILE, save_checkpoint
from .io import FrameWriter, OutputError, atomic_write, frame_arrays, write_json

PROBES_FILE = "probes.csv"  # written by probes.ProbeLog, for a scene with probes
LAST_GOOD, DIVERGED_STATE = "last_good.npz", "diverged_state.npz"  # written when a run diverges
STALE_STATE = (CHECKPOINT, LAST_GOOD, DIVERGED_STATE)  # a fresh run removes an earlier run's
PROBE_UNITS = {"pressure": "Pa", "height": "m"}


class StopRequest:
    """SIGINT/SIGTERM handler for a ``with`` block: remembers the signal so the run stops
    between steps. A second signal raises KeyboardInterrupt at once, but only while
    ``raising`` (stepping, or writing the stop's checkpoint) and only once: elsewhere, the
    summary above all, it is merely remembered, so what is on disk stays whole."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum = None
        self.raising = False
        self.previous = {}

    def __call__(self, signum, frame):
        if self.signum is None:
            self.signum = signum
        elif self.raising:
            self.raising = False
            raise KeyboardInterrupt

    def __enter__(self):
        for sig in self.SIGNALS:
            self.previous[sig] = signal.signal(sig, self)
        return self

    def __exit__(self, *exc):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


class Stopped(Exception):
    """Raised between steps after a stop request."""


class HeadlessRun:
    """``run`` is the bookkeeping saved in checkpoints (frame index, next checkpoint time,
    f64, earlier resumes); a resumed run passes the saved one back in."""

    def __init__(self, sim, scene, out: Path, arch: str, checkpoint_every=None, run=None, progress=True):
        from .checkpoint import identity
        from .scene import scene_to_data

        self.sim, self.scene, self.out, self.arch = sim, scene, Path(out), arch
        run = dict(run or {})
        if "identity" not in run:  # a fresh run: the folder says whose it is before any frame
            for name in STALE_STATE:  # an earlier run's in a --force folder would be taken for this one's
                (self.out / name).unlink(missing_ok=True)
            n = sim.state.n_fluid + sim.state.n_boundary
            run["identity"] = identity(scene.name, scene_to_data(scene), sim.solver_name, n)
            write_json(self.out / RUN_FILE, {"identity": run["identity"], "version": __version__})
        run["resumed"] = list(run.get("resumed", []))
        if sim.metrics.steps:
            run["resumed"].append({"step": sim.metrics.steps, "t": sim.t})
        run.update(scene_name=scene.name, sim_time=scene.time.sim_time, f64=run.get("f64", False))
        self.every = checkpoint_every or run.get("checkpoint_every")
        run["checkpoint_every"] = self.every
        self.next_checkpoint = run.get("next_checkpoint") or (sim.t + self.every if self.every else None)
        self.run_info = run
        self.writer = FrameWriter(self.out, scene.output.format, run.get("frame_index", 0))
        self.writer.remove_from(self.writer.index)  # frames after the checkpoint are recomputed
        self.writer.write_walls(sim)  # format vtk: walls.vtp, once per run folder
        self.probes = self.probe_log(bool(sim.metrics.steps))
        self.bar = progress_bar(scene.time.sim_time) if progress else None
        self.stop = StopRequest()

    def probe_log(self, resumed: bool):
        """The run's ProbeLog (rows after a resumed checkpoint dropped), or None for a
        scene without probes: then no probe kernel is compiled, and a fresh run removes
        the probes.csv of an earlier run in its folder (``--force``)."""
        if not self.scene.probes:
            if not resumed:
                (self.out / PROBES_FILE).unlink(missing_ok=True)
            return None
        from .probes import ProbeLog

        return ProbeLog(self.out / PROBES_FILE, self.sim, self.scene.output.probe_dt, resumed)

    def __call__(self) -> int:
        with self.stop:
            try:
                return self._run()
            except OutputError as exc:
                return self.write_failed(exc)
            finally:
                if self.probes is not None:
                    self.probes.close()
                if self.bar is not None:
                    update_bar(self.bar, self.sim)
                    self.bar.close()
                print_summary(self.sim, self.scene, self.out)

    def _run(self) -> int:
        from .solvers.base import Diverged

        try:
            self.stop.raising = True
            if self.probes is not None:
                self.probes(self.sim)  # the row at t = 0 (none when resumed: it is kept)
            self.sim.run(self.scene.time.sim_time, on_frame=self.writer, on_step=self.on_step)
            self.stop.raising = False
            if self.every:
                self.checkpoint()
            self.finish("ok")
            return EXIT_OK
        except Diverged as exc:
            self.stop.raising = False
            return self.diverged(exc)
        except (Stopped, KeyboardInterrupt) as exc:
            self.stop.raising = False
            return self.interrupted(clean=isinstance(exc, Stopped))
        except OutputError:
            raise
        except Exception as exc:
            self.stop.raising = False
            self.finish("error", reason=f"{type(exc).__name__}: {exc}")
            raise

    def on_step(self, sim) -> None:
        if self.probes is not None:
            self.probes(sim)  # before a checkpoint of this step's clock, which keeps its row
        if self.every and sim.t >= self.next_checkpoint - 1e-12:
            # the first multiple of the period after t (a period far below dt skips many)
            periods = math.floor((sim.t + 1e-12 - self.next_checkpoint) / self.every) + 1
            self.next_checkpoint += max(periods, 1) * self.every
            self.checkpoint()
        if self.bar is not None and sim.metrics.steps % 20 == 0:
            update_bar(self.bar, sim)
        if self.stop.signum is not None:
            self.stop.raising = False  # the wind-down decides where a second signal may stop it
            raise Stopped

    def checkpoint(self) -> None:
        self.run_info.update(frame_index=self.writer.index, next_checkpoint=self.next_checkpoint)
        if self.probes is not None:
            self.probes.sync()  # a resume keeps the rows up to the checkpoint's clock
        save_checkpoint(self.out, self.sim, self.run_info)

    def kept(self) -> str:
        """What a user can go on from, as it is on disk now."""
        from .checkpoint import CheckpointError, read_meta

        n = self.writer.index  # frames 0 to n - 1 are whole (each was renamed into place)
        frames = f"frames 0 to {n - 1} readable" if n else "no frames"
        try:
            t = read_meta(self.out / CHECKPOINT)["t"]
        except (CheckpointError, KeyError, TypeError):
            return f"{frames}, no checkpoint"
        return f"{frames}, the checkpoint of t = {t:.4g} s kept; continue with --resume {self.out}"

    def finish(self, status: str, **extra) -> None:
        if self.probes is not None:
            self.probes.sync()
        summary = {**self.sim.summary(), "status": status, **extra}
        summary.update(taichi_arch=self.arch, version=__version__, scene_parameters=dataclasses.asdict(self.scene))
        if self.scene.probes:
            probes = [{**dataclasses.asdict(p), "unit": PROBE_UNITS[p.kind]} for p in self.scene.probes]
            summary.update(probes=probes, probes_file=PROBES_FILE)
        if self.run_info["resumed"]:
            summary["resumed"] = self.run_info["resumed"]
        write_json(self.out / "summary.json", summary)

    def interrupted(self, clean: bool) -> int:
        """``clean``: stopped between steps, so the state is whole and worth a checkpoint;
        a second signal while it is written abandons it (the previous one stays)."""
        signum = self.stop.signum or signal.SIGINT
        how = "stopped at once by a second signal"
        if clean:
            try:
                self.stop.raising = True
                self.checkpoint()
                self.stop.raising = False
                how = None
            except KeyboardInterrupt:
                how = "a second signal stopped the checkpoint"
            finally:
                self.stop.raising = False
        self.finish("interrupted", signal=signal.Signals(signum).name, **({"stopped": how} if how else {}))
        if how is None:
            note = f"summary and checkpoint written, continue with --resume {self.out}"
        else:
            note = f"{how}; summary written, {self.kept()}"
        print(f"taichi_sph: interrupted at t = {self.sim.t:.4g} s; {note}", file=sys.stderr)
        return 128 + signum

    def write_failed(self, exc: OutputError) -> int:
        """A frame, checkpoint or summary could not be written: say which and what is left."""
        self.stop.raising = False
        what = "disk full" if exc.disk_full else "cannot write"
        try:
            self.finish("write_failed", reason=f"{what}: {exc.filename} ({exc.strerror})")
        except OutputError:
            pass  # the disk is as full for the summary
        print(
            f"taichi_sph: error: {what} writing {exc.filename} ({exc.strerror}) at t = {self.sim.t:.4g} s; "
            f"{self.kept()}",
            file=sys.stderr,
        )
        return EXIT_DISK_FULL if exc.disk_full else EXIT_ERROR

    def diverged(self, exc) -> int:
        """Summary ``diverged``, the failing state, and the last good state: the last frame
        written, or for a resumed run that diverged before its first frame the checkpoint
        it resumed from (every step up to either passed the health check)."""
        w, sim = self.writer, self.sim
        self._save_npz(DIVERGED_STATE, frame_arrays(sim))
        if w.last is not None:
            last_good = {"t": float(w.last["t"]), "frame": w.last_path.name, "file": LAST_GOOD}
            self._save_npz(LAST_GOOD, w.last)
            what = "last good frame"
        else:
            from .checkpoint import CHECKPOINT

            last_good = {"t": float(self.run_info["resumed"][-1]["t"]), "file": CHECKPOINT}
            what = "no frame since the resume; last good state"
        self.finish(
            "diverged", reason=str(exc), diverged_at={"step": sim.metrics.steps, "t": sim.t}, last_good=last_good
        )
        where = self.out / last_good["file"]
        print(f"taichi_sph: diverged at {exc}; {what} (t = {last_good['t']:.4g} s) in {where}", file=sys.stderr)
        return EXIT_DIVERGED

    def _save_npz(self, name: str, data: dict) -> None:
        atomic_write(self.out / name, lambda f: np.savez_compressed(f, **data))


def print_summary(sim, scene, out: Path) -> None:
    m = sim.summary()
    fluid = f"{sim.state.n_fluid} fluid"
    if scene.obstacles:
        fluid += f" ({sum(m['fluid_removed_by_obstacles'])} removed by obstacles)"
    print(
        f"{scene.name} [{sim.solver_name}, {fluid} + {sim.state.n_boundary} boundary particles]: "
        f"{m['steps']} steps to t = {m['sim_time']:.4g} s in {m['wall_s']:.1f} s "
        f"({m['steps_per_s']:.0f} steps/s, {m['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s), "
        f"density error {m['density_error_avg_pct']:.3f} % mean, {m['density_error_max_pct']:.2f} % max -> {out}"
    )


def progress_bar(total: float):
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="s",
        unit_scale=False,
        mininterval=1.0,
        bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s sim [{elapsed}<{remaining}{postfix}]",
    )


def update_bar(bar, sim) -> None:
    bar.n = min(sim.t, bar.total)
    m, last = sim.metrics, sim.metrics.last
    post = {"steps/s": f"{m.steps / m.wall_s:.0f}" if m.wall_s else "-"}
    if last is not None:
        post["rho err"] = f"{100 * last.density_error_avg:.2f}%"
    if sim.solver_name == "pcisph" and m.steps:
        post["iter"] = f"{m.iterations_sum / m.steps:.1f}"
        post["nonconv"] = f"{100 * m.nonconverged / m.steps:.0f}%"
        if m.retries:
            post["redone"] = str(m.retries)  # steps redone at half dt
    bar.set_postfix(post, refresh=True)
