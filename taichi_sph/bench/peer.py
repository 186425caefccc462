"""SPlisHSPlasH 2.19's numbers on the same dam breaks, from ``data/peer_splishsplash_2_19.csv``
(each row names its machine and date; docs/peer/ has the scripts that produced them):
its speed as published for another 2-core machine and as timed beside ours (the newest timing), its density error and
its surge front, put beside our rows by ``add_peer_columns`` and ``add_peer_front``."""

import csv
from importlib import resources


def _load() -> dict:
    """source -> {(case, solver): row}, numbers as floats (absent ones left out)."""
    tables: dict = {}
    text = resources.files("taichi_sph").joinpath("data/peer_splishsplash_2_19.csv").read_text()
    for row in csv.DictReader(text.splitlines()):
        values = {
            k: (v if k in ("source", "machine", "date", "case", "solver") else float(v)) for k, v in row.items() if v
        }
        key = (row["case"], row["solver"])
        if row["source"] == "timed":  # one timing per machine and day
            key = (row["case"], row["solver"], row["date"], row["machine"])
        tables.setdefault(row["source"], {})[key] = values
    return tables


_TABLES = _load()


def _pairs(source: str, *keys: str) -> dict:
    return {k: tuple(r[c] for c in keys) for k, r in _TABLES[source].items()}


PEER = _pairs("target", "wall_s_per_sim_s", "particle_steps_per_s")  # (wall s per simulated s, particle-steps/s)
# machine and date of the newest timing: of the newest date, the last listed
TIMED_ON = max(reversed(list(_TABLES["timed"].values())), key=lambda r: r["date"])
PEER_HERE = {  # that timing's rows: the peer timed in turn with taichi_sph on one machine
    (case, solver): (r["wall_s_per_sim_s"], r["particle_steps_per_s"])
    for (case, solver, date, machine), r in _TABLES["timed"].items()
    if (date, machine) == (TIMED_ON["date"], TIMED_ON["machine"])
}
PEER_ERROR = _pairs("error", "density_error_avg_pct", "density_error_step_max_pct", "dt_mean_s")
PEER_FRONT = _pairs("front", "front_rms_pct", "front_rms_shifted_pct")  # relative RMS %, unshifted and shifted
# the peer's numbers beside ours: (row key prefix, ratio key prefix, printed label, table)
PEER_SOURCES = (
    ("peer", "speedup", "peer published", PEER),
    ("peer_here", "speedup_here", f"peer timed {TIMED_ON['date']}", PEER_HERE),
)


def add_peer_columns(row: dict) -> None:
    """The peer's speed beside ours: its published numbers (``peer_*``) and as timed
    (``peer_here_*``), with the ratios; a PCISPH row also gets the peer's DFSPH wall time
    per simulated second (``peer_dfsph_*``, ``peer_here_dfsph_*``)."""
    case, solver = row["case"], row["solver"]
    for prefix, ratio, _, table in PEER_SOURCES:
        if (case, solver) in table:
            wall, particle_steps = table[(case, solver)]
            row[f"{prefix}_wall_s_per_sim_s"], row[f"{prefix}_particle_steps_per_s"] = wall, particle_steps
            row[f"{ratio}_particle_steps"] = row["particle_steps_per_s"] / particle_steps
            row[f"{ratio}_wall_per_sim_s"] = wall / row["wall_s_per_sim_s"]
        if solver == "pcisph" and (case, "dfsph") in table:
            row[f"{prefix}_dfsph_wall_s_per_sim_s"] = table[(case, "dfsph")][0]


def add_peer_front(row: dict) -> None:
    """The peer's front error beside ours (``peer_front_rms_pct`` and its shifted twin);
    a PCISPH row also gets the peer's DFSPH front (``peer_dfsph_front_rms_pct``, ...)."""
    case, solver = row["case"], row["solver"]
    peers = [(solver, "peer_front")] + ([("dfsph", "peer_dfsph_front")] if solver == "pcisph" else [])
    for peer_solver, prefix in peers:
        if (case, peer_solver) in PEER_FRONT:
            row[f"{prefix}_rms_pct"], row[f"{prefix}_rms_shifted_pct"] = PEER_FRONT[(case, peer_solver)]
