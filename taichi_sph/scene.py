"""Scenes: read from ``scenes/*.toml`` into the dataclasses of ``scene_model``.

A scene file holds only what differs from the defaults there. Unknown keys, wrong
types, wrong vector lengths and impossible geometry raise :class:`SceneError` with a
one-line message naming the key. No Taichi import: a scene is checked before Taichi
starts.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing

from .scene_files import file_kind, list_scenes, scene_path
from .scene_model import (
    BOUNDARIES,
    EOS,
    FRAME_FORMATS,
    KERNELS,
    OBSTACLE_KEYS,
    PROBE_KEYS,
    PROBE_KINDS,
    SECTIONS,
    SOLVERS,
    VISCOSITY_MODELS,
    Block,
    Obstacle,
    Output,
    Probe,
    Scene,
    SceneError,
)

TOP_LEVEL = ("description", "dim", "solver")
CHOICES = {
    ("tank", "boundary"): BOUNDARIES,
    ("tank", "volume"): ("lattice", "akinci"),
    ("physics", "kernel"): KERNELS,
    ("physics", "viscosity_model"): VISCOSITY_MODELS,
    ("wcsph", "eos"): EOS,
    ("wcsph", "density"): ("summation", "continuity"),
    ("pcisph", "error_measure"): ("mean", "max"),
    ("output", "format"): FRAME_FORMATS,
    ("output", "probe_pressure"): ("carried", "shepard"),
    ("probe", "kind"): PROBE_KINDS,
    ("", "solver"): SOLVERS,
}
MAX_STEP_RETRIES = 10  # dt / 1024; delta grows as 1/dt^2
MAX_ITERATIONS = 1000  # PCISPH's loop: the paper's converges in a few; beyond this a step never ends
MAX_SUPPORT_FACTOR = 12.0  # support radius in r (the scenes use 4-6); the neighbour lists grow as its dim-th power
MAX_NEIGHBOR_SKIN = 1.0  # WCSPH's Verlet skin, a fraction of the support (0.2 by default)
NON_NEGATIVE = {
    ("tank", "restitution"),
    ("physics", "viscosity"),
    ("physics", "boundary_viscosity"),
    ("physics", "gravity_ramp"),
    ("time", "dt"),
    ("wcsph", "speed_of_sound"),
    ("wcsph", "stiffness"),
    ("wcsph", "neighbor_skin"),
    ("wcsph", "density_diffusion"),
    ("pcisph", "warm_start"),
    ("pcisph", "max_shift"),
    ("pcisph", "acoustic_cfl"),
}


# Every scene number, vector components included, must be finite and at most this in
# magnitude: SI values of a scene are far below it, and beyond it products such as
# rho0 c^2 or tank size / spacing overflow float32 (3.4e38) or the particle counts.
MAX_MAGNITUDE = 1e12
# Non-zero scalars (lengths, times, coefficients) must be at least this: below it a
# divisor such as frame_dt or the spacing turns counts into inf, or a step into 0 in f32.
MIN_MAGNITUDE = 1e-12


def _finite(where: str, value: float) -> float:
    if not math.isfinite(value) or abs(value) > MAX_MAGNITUDE:
        raise SceneError(f"{where}: expected a finite number of magnitude <= {MAX_MAGNITUDE:g}, got {value!r}")
    return float(value)


def _coerce(where: str, value, annotation, dim: int):
    """Check one value against its dataclass annotation; return the typed value."""
    hint = typing.get_args(annotation) if typing.get_origin(annotation) else ()
    if annotation in ("bool", bool):
        if not isinstance(value, bool):
            raise SceneError(f"{where}: expected true or false, got {value!r}")
        return value
    if annotation in ("int", int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(f"{where}: expected an integer, got {value!r}")
        return value
    if annotation in ("float", float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{where}: expected a number, got {value!r}")
        return _finite(where, value)
    if annotation in ("str", str):
        if not isinstance(value, str):
            raise SceneError(f"{where}: expected a string, got {value!r}")
        return value
    if "tuple" in str(annotation) or hint:
        if not isinstance(value, list) or not all(
            isinstance(c, (int, float)) and not isinstance(c, bool) for c in value
        ):
            raise SceneError(f"{where}: expected a list of {dim} numbers, got {value!r}")
        if len(value) != dim:
            raise SceneError(f"{where}: expected {dim} components (dim = {dim}), got {len(value)}")
        return tuple(_finite(f"{where}[{i}]", c) for i, c in enumerate(value))
    raise SceneError(f"{where}: unsupported value {value!r}")  # pragma: no cover


def _locator(source: str, origins: dict | None):
    """``where(dotted)``: the flag that set a key (``--set tank.size=...``), else ``file: key``."""
    origins = origins or {}

    def where(key: str, *causes: str) -> str:
        if key in origins:
            return origins[key]
        cause = next((origins[c] for c in causes if c in origins), None)
        return f"{cause}: {key}" if cause else f"{source}: {key}"

    return where


def _build(cls, table: dict, section: str, source: str, dim: int, where=None):
    where_of = where or _locator(source, None)
    if not isinstance(table, dict):
        raise SceneError(f"{where_of(section)}: [{section}] must be a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in table.items():
        vector = "tuple" in str(fields[key].type) if key in fields else False
        where = where_of(f"{section}.{key}", *(("dim",) if vector else ()))
        if key not in fields:
            raise SceneError(f"{where}: unknown key (known: {', '.join(fields)})")
        values[key] = _coerce(where, value, fields[key].type, dim)
        choices = CHOICES.get((section.partition("[")[0], key))  # probe[0] -> probe
        if choices and values[key] not in choices:
            raise SceneError(f"{where}: {value!r} is not one of {', '.join(choices)}")
    return cls(**values)


ARRAYS = {"probe": (Probe, PROBE_KEYS), "obstacle": (Obstacle, OBSTACLE_KEYS)}  # [[name]]: class, keys each sets


def _tables(name: str, value, source: str, dim: int, where) -> tuple:
    """The ``[[probe]]`` or ``[[obstacle]]`` tables; each sets all of its ARRAYS keys."""
    cls, keys = ARRAYS[name]
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise SceneError(f"{source}: {name}: use one or more [[{name}]] tables")
    for k, table in enumerate(value):
        missing = [key for key in keys if key not in table]
        if missing:
            raise SceneError(
                f"{where(f'{name}[{k}]')}: missing {', '.join(missing)} (each [[{name}]] sets {', '.join(keys)})"
            )
    return tuple(_build(cls, t, f"{name}[{k}]", source, dim, where) for k, t in enumerate(value))


def _check_probes(scene: Scene, at) -> None:
    """Names usable as CSV columns and unique, known kinds, positions in the tank."""
    seen = set()
    for k, probe in enumerate(scene.probes):
        name = probe.name
        if not name or name != name.strip() or name == "t" or any(c in name for c in ",\"'") or not name.isprintable():
            raise SceneError(
                f"{at(f'probe[{k}].name')}: {name!r} cannot name a probes.csv column "
                "(non-empty, not 't', no commas, quotes, control characters or surrounding spaces)"
            )
        if name in seen:
            raise SceneError(f"{at(f'probe[{k}].name')}: duplicate probe name {name!r}")
        seen.add(name)
        if probe.kind not in PROBE_KINDS:
            raise SceneError(f"{at(f'probe[{k}].kind')}: {probe.kind!r} is not one of {', '.join(PROBE_KINDS)}")
        where = at(f"probe[{k}].position", "dim")
        if len(probe.position) != scene.dim:
            raise SceneError(f"{where}: expected {scene.dim} components (dim = {scene.dim}), got {len(probe.position)}")
        for i, (c, size) in enumerate(zip(probe.position, scene.tank.size)):
            if not -1e-9 <= c <= size + 1e-9:
                raise SceneError(
                    f"{at(f'probe[{k}].position', 'tank.size')}: {c} on axis {i} is outside the tank [0, {size}]"
                )


def _positive(where: str, value: float, allow_zero: bool = False) -> None:
    if value < 0 or (value == 0 and not allow_zero):
        raise SceneError(f"{where}: must be {'>= 0' if allow_zero else '> 0'}, got {value}")
    if 0 < value < MIN_MAGNITUDE:
        raise SceneError(f"{where}: {value!r} is too small to compute with (use 0 or >= {MIN_MAGNITUDE:g})")


def validate(scene: Scene, source: str, origins: dict | None = None) -> Scene:
    """Geometry and range checks that need more than one value."""
    at = _locator(source, origins)
    d = scene.dim
    for section in SECTIONS:
        obj = getattr(scene, section)
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            where = at(f"{section}.{f.name}")
            if isinstance(v, tuple) and len(v) != d:
                raise SceneError(f"{where}: expected {d} components (dim = {d}), got {len(v)}")
            if isinstance(v, float) and f.name not in ("gravity",):
                _positive(where, v, allow_zero=(section, f.name) in NON_NEGATIVE)
    for i, s in enumerate(scene.tank.size):
        _positive(f"{at('tank.size')}[{i}]", s)
    if scene.tank.layers < 1:
        raise SceneError(f"{at('tank.layers')}: must be >= 1, got {scene.tank.layers}")
    if scene.tank.restitution > 1:
        raise SceneError(f"{at('tank.restitution')}: must be in [0, 1], got {scene.tank.restitution}")
    r = scene.particles.radius
    if 2 * r > min(scene.tank.size):
        raise SceneError(f"{at('particles.radius', 'tank.size')}: {r} m is too large for a tank of {scene.tank.size} m")
    if not 2.0 <= scene.particles.support_factor <= MAX_SUPPORT_FACTOR:
        raise SceneError(
            f"{at('particles.support_factor')}: must be in [2, {MAX_SUPPORT_FACTOR:g}], got {scene.particles.support_factor}"
        )
    if scene.wcsph.neighbor_skin > MAX_NEIGHBOR_SKIN:
        raise SceneError(
            f"{at('wcsph.neighbor_skin')}: must be in [0, {MAX_NEIGHBOR_SKIN:g}] (a fraction of the support radius), "
            f"got {scene.wcsph.neighbor_skin}"
        )
    if scene.time.cfl > 1:
        raise SceneError(f"{at('time.cfl')}: must be in (0, 1], got {scene.time.cfl}")
    p = scene.pcisph
    if not 0.0 <= p.warm_start <= 1.0:
        raise SceneError(
            f"{at('pcisph.warm_start')}: must be in [0, 1] (a fraction of the last step's pressure), got {p.warm_start}"
        )
    if not 0 <= p.step_retries <= MAX_STEP_RETRIES:
        raise SceneError(
            f"{at('pcisph.step_retries')}: must be in [0, {MAX_STEP_RETRIES}] (each halves dt, or delta where the loop diverged), got {p.step_retries}"
        )
    if p.min_iterations < 1 or p.max_iterations < p.min_iterations or p.max_iterations > MAX_ITERATIONS:
        raise SceneError(
            f"{at('pcisph.min_iterations/max_iterations', 'pcisph.min_iterations', 'pcisph.max_iterations')}: "
            f"need 1 <= min <= max <= {MAX_ITERATIONS}, got {p.min_iterations}, {p.max_iterations}"
        )
    if not scene.blocks:
        raise SceneError(f"{source}: block: a scene needs at least one fluid block")
    for k, b in enumerate(scene.blocks):
        for i in range(d):
            if b.max[i] <= b.min[i]:
                raise SceneError(f"{at(f'block[{k}]')}: min {b.min[i]} >= max {b.max[i]} on axis {i}")
            if b.max[i] - b.min[i] < 2 * r:
                raise SceneError(
                    f"{at(f'block[{k}]', 'particles.radius')}: extent along axis {i} must be >= 2r = {2 * r} m"
                )
            if b.min[i] < -1e-9 or b.max[i] > scene.tank.size[i] + 1e-9:
                raise SceneError(
                    f"{at(f'block[{k}]', 'tank.size')}: [{b.min[i]}, {b.max[i]}] on axis {i} is outside the tank "
                    f"[0, {scene.tank.size[i]}]"
                )
    _check_probes(scene, at)
    if scene.obstacles:
        from .obstacles import check_obstacles  # (obstacles.py imports SceneError from here)

        check_obstacles(scene, at)
    return scene


def _apply_overrides(data: dict, overrides: dict, labels: dict) -> dict:
    """Put ``section.key`` overrides into the TOML dict; each must name a real key.
    Returns the origin label of every overridden key (the flag, for error messages)."""
    origins = {}
    for dotted, value in overrides.items():
        label = labels.get(dotted, f"--set {dotted}")
        section, _, key = dotted.rpartition(".")
        if not section:
            if key not in TOP_LEVEL:
                raise SceneError(f"{label}: unknown key {key!r} (known top-level keys: {', '.join(TOP_LEVEL)})")
            data[key] = value
        elif section in SECTIONS:
            known = [f.name for f in dataclasses.fields(SECTIONS[section])]
            if key not in known:
                raise SceneError(f"{label}: unknown key {key!r} in [{section}] (known: {', '.join(known)})")
            data.setdefault(section, {})
            if not isinstance(data[section], dict):
                raise SceneError(f"{label}: [{section}] is not a table in the scene file")
            data[section][key] = value
        else:
            raise SceneError(f"{label}: unknown section {section!r} (known: {', '.join(SECTIONS)})")
        origins[dotted] = label
    return origins


def parse_scene(data: dict, name: str, source: str, overrides: dict | None = None, labels: dict | None = None) -> Scene:
    """Build a Scene from a TOML dict plus ``section.key`` overrides; ``labels`` names the
    flag each override came from (default ``--set section.key``)."""
    if overrides:  # the file must hold on its own: a value a flag replaces is still read
        try:
            parse_scene(data, name, source)
        except SceneError as exc:
            raise SceneError(f"{exc} (the scene file must be valid without the flags that override it)") from None
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    origins = _apply_overrides(data, overrides or {}, labels or {})
    where = _locator(source, origins)
    dim = data.get("dim", Scene.dim)
    if dim not in (2, 3) or isinstance(dim, bool):
        raise SceneError(f"{where('dim')}: must be 2 or 3, got {dim!r}")
    values: dict = {"name": name}
    for key, value in data.items():
        if key in SECTIONS:
            values[key] = _build(SECTIONS[key], value, key, source, dim, where)
        elif key == "block":
            if not isinstance(value, list) or not value or not all(isinstance(t, dict) for t in value):
                raise SceneError(f"{source}: block: use one or more [[block]] tables")
            for k, table in enumerate(value):
                if missing := [key for key in ("min", "max") if key not in table]:
                    raise SceneError(
                        f"{where(f'block[{k}]')}: missing {', '.join(missing)} (each [[block]] sets min, max)"
                    )
            values["blocks"] = tuple(_build(Block, b, f"block[{k}]", source, dim, where) for k, b in enumerate(value))
        elif key in ARRAYS:
            values[f"{key}s"] = _tables(key, value, source, dim, where)
        elif key in TOP_LEVEL:
            values[key] = _coerce(where(key), value, Scene.__annotations__[key], dim)
            if (choices := CHOICES.get(("", key))) and values[key] not in choices:
                raise SceneError(f"{where(key)}: {value!r} is not one of {', '.join(choices)}")
        else:
            known = ", ".join([*TOP_LEVEL, "block", *ARRAYS, *SECTIONS])
            raise SceneError(f"{source}: {key}: unknown key (known: {known})")
    for key, cls in SECTIONS.items():  # defaults for sections with vectors must match dim
        values.setdefault(key, cls())
    if "size" not in (data.get("tank") or {}) and dim == 3:
        values["tank"] = dataclasses.replace(values["tank"], size=(2.0, 1.2, 0.5))
    if "blocks" not in values and dim == 3:
        values["blocks"] = (Block(min=(0.0, 0.0, 0.0), max=(0.5, 1.0, 0.5)),)
    return validate(Scene(**values), source, origins)


def scene_to_data(scene: Scene) -> dict:
    """The TOML-shaped dict of a scene (``parse_scene`` inverts it); for checkpoints.
    ``output.probe_dt`` and ``probe_pressure`` are left out of a scene without probes while they are the defaults,
    so such a scene's checkpoints and run identity are those of versions before probes."""

    def table(obj) -> dict:
        out = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if v is not None:
                out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    data = {key: getattr(scene, key) for key in TOP_LEVEL}
    data.update({key: table(getattr(scene, key)) for key in SECTIONS})
    data["block"] = [table(b) for b in scene.blocks]
    if scene.probes:
        data["probe"] = [table(p) for p in scene.probes]
    else:  # a scene without probes keeps the data it had before them while they are the defaults
        for key in ("probe_dt", "probe_pressure"):
            if getattr(scene.output, key) == getattr(Output(), key):
                del data["output"][key]
    if scene.obstacles:  # (a scene without keeps the data, and run identity, it had before them)
        data["obstacle"] = [table(o) for o in scene.obstacles]
    return data


def load_scene(name_or_path: str, overrides: dict | None = None, labels: dict | None = None) -> Scene:
    """Load ``scenes/<name>.toml`` or a path; raise SceneError on any problem."""
    path = scene_path(name_or_path)
    kind = file_kind(path)
    if kind:
        raise SceneError(f"{name_or_path}: {path} is {kind}, not a regular file (a scene is a .toml file)")
    if not path.is_file():
        known = ", ".join(list_scenes()) or "none"
        raise SceneError(f"{name_or_path}: no such scene file {path} (shipped scenes: {known})")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: TOML syntax error: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path}: cannot read: {exc}") from None
    if not data:  # a failed save, not a request for every default
        raise SceneError(f"{path}: empty scene file (no keys; a scene sets at least dim = 2 or 3)")
    return parse_scene(data, path.stem, str(path), overrides, labels)


def parse_override(text: str) -> tuple[str, object]:
    """``section.key=value`` -> (``section.key``, TOML-typed value; bare words are strings)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise SceneError(f"--set {text}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.strip(), value
