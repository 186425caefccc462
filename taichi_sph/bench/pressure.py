"""The bench's wall-pressure runs: the experiments (Buchner 2002; Kleefsman et al. 2005),
probes recorded along a run, and a row per probe with its impact, level, noise and
second peak in the experiments' units T = t sqrt(g / H), P = p / (rho0 g H)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .validation import dimensionless_metrics, find_reference, load_reference, pressure_metrics

BUCHNER, OBSTACLE = "dam_break_buchner", "dam_break_obstacle"


@dataclass(frozen=True)
class PressureCase:
    """A wall-pressure experiment: its probes' reference files, the windows of T = t sqrt(g/H)."""

    references: dict  # probe name -> reference CSV of (T, P = p / (rho0 g H))
    experiment: str
    level_window: tuple[float, float]
    peak_window: tuple[float, float] | None  # where the second peak is looked for
    T_end: float


PRESSURE_CASES = {
    BUCHNER: PressureCase({"P1": "buchner_2002_pressure_p1.csv"}, "Buchner (2002)", (3.2, 5.2), (5.2, 6.5), 6.9),
    OBSTACLE: PressureCase(
        {"P1": "kleefsman_2005_pressure_p1.csv", "P3": "kleefsman_2005_pressure_p3.csv"},
        "Kleefsman et al. (2005)",
        (3.0, 5.0),
        None,
        5.0,
    ),
}


def probe_recorder(sim):
    """A per-step callback that appends (t, values...) to ``sim.probe_series`` at t = 0 and
    at the first step past each multiple of ``output.probe_dt`` (as probes.csv)."""
    sim.probe_series = []
    if not sim.scene.probes:
        return lambda s: None
    from ..probes import ProbeSet, probe_slot

    probes = ProbeSet(sim.scene.probes, sim.solver, sim.state)
    probe_dt = sim.scene.output.probe_dt
    last = [-1]

    def record(s):
        slot = probe_slot(s.t, probe_dt)
        if slot > last[0]:
            s.probe_series.append([s.t, *probes.sample().tolist()])
            last[0] = slot

    record(sim)
    return record


def probe_rows(row: dict, sim) -> list[dict]:
    """One row per probe of a wall-pressure case: P = p / (rho0 g H) against T = t sqrt(g / H)
    (json: ``probe_TP``), impact, level, noise and second peak (``pressure_metrics``)."""
    scene, case = sim.scene, PRESSURE_CASES[sim.scene.name]
    H, rho0 = scene.fluid_height, scene.physics.rest_density
    g = math.sqrt(sum(c * c for c in scene.gravity))
    series = np.asarray(sim.probe_series, float).reshape(-1, len(scene.probes) + 1)
    rows = []
    for k, probe in enumerate(scene.probes):
        out = {**row, "probe": probe.name}
        t, p = series[:, 0], series[:, k + 1]
        out["probe_TP"] = np.column_stack([t * math.sqrt(g / H), p / (rho0 * g * H)]).round(5).tolist()
        if row["status"] == "ok" and len(t) > 2:
            m = pressure_metrics(t, p, rho0, g, H, case.level_window, case.peak_window)
            values = {"impact_T": m.impact_T, "level_P": m.level, "noise_P": m.noise, "second_peak_T": m.second_peak_T}
            out |= {key: _finite(v) for key, v in values.items()}
        rows.append(out)
    return rows


def experiment_metrics(scene_name: str) -> dict:
    """The experiments' own impact, level and second peak, from their scatter sorted by T,
    by the rules of ``dimensionless_metrics`` (impact the first T with P > 0.3, level the
    mean P in the window, peak the T of the largest P)."""
    case = PRESSURE_CASES[scene_name]
    out = {}
    for probe, name in case.references.items():
        ref = load_reference(find_reference(name))
        ref = ref[np.argsort(ref[:, 0])]
        m = dimensionless_metrics(ref[:, 0], ref[:, 1], case.level_window, case.peak_window)
        entry = {"file": name, "impact_T": _finite(m.impact_T), "level_P": _finite(m.level)}
        if case.peak_window:
            entry["second_peak_T"] = _finite(m.second_peak_T)
        out[probe] = entry
    return out


def _finite(v: float) -> float | None:
    """v, or None where the series has no such value (nan)."""
    return v if math.isfinite(v) else None
