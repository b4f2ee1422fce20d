"""YAML scenario files: load, save, and resolve a scenario spec (registry name or file).

The format is documented, with a full example, in ``config/scenarios/README.md``. In short::

    name: corridor                  # required, non-empty string
    time_limit: 26.0                # required, seconds > 0
    defaults: {radius: 0.12}        # optional, applied to every robot that does not set the key
    robots:                         # required, non-empty list
    - {start: [-4.3, -0.6, 0.0], goal: [4.3, -0.6]}
    - {start: [4.3, 0.0, 3.141593], goal: [-4.3, 0.0], shape: rect, size: [0.4, 0.3]}
    obstacles:                      # optional; each list optional
      segments: [[-5.0, -1.1, 5.0, -1.1]]
      circles: [[0.0, 0.0, 0.3]]
      polygons: [[[1.1, -1.1], [1.9, -1.1], [1.9, -0.5], [1.1, -0.5]]]

Every problem in a file raises :class:`~drl_maca.sim.scenario.ScenarioError` whose message starts
with the file name and the path of the offending field, e.g.
``circle.yaml: robots[3].goal: expected 2 numbers, got 3``.
"""
from __future__ import annotations

import difflib
import math
import os
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from drl_maca.sim.scenario import DEFAULT_RADIUS, SHAPES, RobotSpec, Scenario, ScenarioError, ScenarioGenerator

__all__ = [
    "load_scenario_file",
    "save_scenario_file",
    "scenario_to_dict",
    "scenario_from_dict",
    "resolve_scenario",
    "export_builtin",
    "check_goals_apart",
    "FileScenarioGenerator",
]

TOP_KEYS = ("name", "time_limit", "defaults", "robots", "obstacles")
TOP_REQUIRED = ("name", "time_limit", "robots")
ROBOT_KEYS = ("start", "goal", "shape", "radius", "size", "vertices", "noncooperative", "speed")
ROBOT_REQUIRED = ("start", "goal")
DEFAULT_KEYS = ("shape", "radius", "size", "vertices", "noncooperative", "speed")
OBSTACLE_KEYS = ("segments", "circles", "polygons")
#: Which footprint key each shape uses.
_SHAPE_KEY = {"disc": "radius", "rect": "size", "polygon": "vertices"}


class _FieldError(Exception):
    """Internal: a problem at a field path (turned into a ScenarioError with the file name)."""

    def __init__(self, path: str, message: str):
        super().__init__(f"{path}: {message}" if path else message)


# ----------------------------------------------------------------------------- YAML plumbing
def _yaml():
    import yaml

    return yaml


def _loader_class():
    yaml = _yaml()

    class UniqueKeyLoader(yaml.SafeLoader):
        """SafeLoader that rejects duplicate mapping keys (a silent overwrite hides typos)."""

    def construct_mapping(loader, node, deep=False):
        loader.flatten_mapping(node)
        seen = {}
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            try:
                hash(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark, "found an unhashable key", key_node.start_mark)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark,
                    f"found duplicate key {key!r} (first at line {seen[key] + 1})", key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

    UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    return UniqueKeyLoader


class _Flow(list):
    """A list written in YAML flow style ([a, b, c])."""


class _FlowMap(dict):
    """A mapping written in YAML flow style ({a: 1, b: 2})."""


def _dumper_class():
    yaml = _yaml()

    class Dumper(yaml.SafeDumper):
        pass

    Dumper.add_representer(_Flow, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))
    Dumper.add_representer(_FlowMap, lambda d, v: d.represent_mapping("tag:yaml.org,2002:map", v.items(), flow_style=True))
    return Dumper


# ----------------------------------------------------------------------------- field checks
def _type_name(v) -> str:
    return "null" if v is None else type(v).__name__


def _number(v, path: str, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        hint = ""
        if isinstance(v, str):
            try:
                float(v)
                hint = " (YAML read it as text: write exponents with a dot and a sign, e.g. 1.0e-3, or plain decimals)"
            except ValueError:
                pass
            raise _FieldError(path, f"expected a number, got string {v!r}{hint}")
        raise _FieldError(path, f"expected a number, got {_type_name(v)} {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise _FieldError(path, f"expected a finite number, got {v!r}")
    if positive and x <= 0:
        raise _FieldError(path, f"must be > 0, got {v!r}")
    return x


def _vec(v, n: int, path: str) -> tuple:
    if not isinstance(v, (list, tuple)):
        raise _FieldError(path, f"expected a list of {n} numbers, got {_type_name(v)} {v!r}")
    if len(v) != n:
        raise _FieldError(path, f"expected {n} numbers, got {len(v)}")
    return tuple(_number(x, f"{path}[{k}]") for k, x in enumerate(v))


def _list(v, path: str, allow_none: bool = True) -> list:
    if v is None and allow_none:
        return []
    if not isinstance(v, (list, tuple)):
        raise _FieldError(path, f"expected a list, got {_type_name(v)} {v!r}")
    return list(v)


def _mapping(v, path: str, allow_none: bool = True) -> dict:
    if v is None and allow_none:
        return {}
    if not isinstance(v, dict):
        raise _FieldError(path, f"expected a mapping (key: value), got {_type_name(v)} {v!r}")
    return v


def _check_keys(d: dict, allowed, path: str, required=()):
    for k in d:
        if not isinstance(k, str) or k not in allowed:
            close = difflib.get_close_matches(str(k), allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            where = f"{path}.{k}" if path else str(k)
            raise _FieldError(where, f"unknown key{hint}; allowed keys: {', '.join(allowed)}")
    for k in required:
        if k not in d:
            where = f"{path}.{k}" if path else k
            raise _FieldError(where, "missing required field")


def _check_defaults(defaults: dict) -> None:
    """Type-check the values of ``defaults`` even if no robot uses them."""
    if "shape" in defaults and (not isinstance(defaults["shape"], str) or defaults["shape"] not in SHAPES):
        raise _FieldError("defaults.shape", f"must be one of {', '.join(SHAPES)}, got {defaults['shape']!r}")
    if "radius" in defaults:
        _number(defaults["radius"], "defaults.radius", positive=True)
    if "size" in defaults:
        _vec(defaults["size"], 2, "defaults.size")
    if "vertices" in defaults:
        for k, v in enumerate(_list(defaults["vertices"], "defaults.vertices", allow_none=False)):
            _vec(v, 2, f"defaults.vertices[{k}]")
    if "noncooperative" in defaults and not isinstance(defaults["noncooperative"], bool):
        v = defaults["noncooperative"]
        raise _FieldError("defaults.noncooperative", f"expected true or false, got {_type_name(v)} {v!r}")
    if "speed" in defaults:
        _number(defaults["speed"], "defaults.speed", positive=True)


def _robot(d: dict, defaults: dict, path: str) -> RobotSpec:
    d = _mapping(d, path, allow_none=False)
    _check_keys(d, ROBOT_KEYS, path, ROBOT_REQUIRED)
    merged = {**defaults, **d}
    start = _vec(d["start"], 3, f"{path}.start")
    goal = _vec(d["goal"], 2, f"{path}.goal")
    src = lambda k: f"{path}.{k}" if k in d else f"defaults.{k}"  # noqa: E731
    shape = merged.get("shape", "disc")
    if not isinstance(shape, str) or shape not in SHAPES:
        raise _FieldError(src("shape"), f"must be one of {', '.join(SHAPES)}, got {shape!r}")
    # A footprint key of another shape set on the robot itself is a mistake (keys from defaults
    # that do not apply to this robot's shape are ignored).
    for other, key in _SHAPE_KEY.items():
        if other != shape and key in d:
            raise _FieldError(f"{path}.{key}", f"only used by shape: {other}, but this robot is shape: {shape}")
    noncoop = merged.get("noncooperative", False)
    if not isinstance(noncoop, bool):
        raise _FieldError(src("noncooperative"), f"expected true or false, got {_type_name(noncoop)} {noncoop!r}")
    if "speed" in d and not noncoop:
        raise _FieldError(f"{path}.speed", "only used by non-cooperative robots (set noncooperative: true)")
    kw: dict[str, Any] = {"start": start, "goal": goal, "shape": shape, "noncooperative": noncoop}
    key = _SHAPE_KEY[shape]
    if shape == "disc":
        kw["radius"] = _number(merged["radius"], src("radius"), positive=True) if "radius" in merged else DEFAULT_RADIUS
    elif key not in merged:
        raise _FieldError(f"{path}.{key}", f"missing required field (a {shape} robot needs {key})")
    elif shape == "rect":
        kw["size"] = _vec(merged["size"], 2, src("size"))
    else:
        verts = _list(merged["vertices"], src("vertices"), allow_none=False)
        kw["vertices"] = [_vec(v, 2, f"{src('vertices')}[{k}]") for k, v in enumerate(verts)]
    if noncoop:
        if "speed" not in merged:
            raise _FieldError(f"{path}.speed", "missing required field (a non-cooperative robot needs speed [m/s])")
        kw["speed"] = _number(merged["speed"], src("speed"), positive=True)
    return RobotSpec(**kw)


def scenario_from_dict(data: Any) -> Scenario:
    """Build and validate a Scenario from the parsed YAML structure (see the module doc).

    Raises ScenarioError naming the field path (without a file name).
    """
    try:
        return _from_dict(data)
    except _FieldError as exc:
        raise ScenarioError(str(exc)) from None


def _from_dict(data: Any) -> Scenario:
    if data is None:
        raise _FieldError("", "the file is empty; it needs at least name, time_limit and robots")
    if not isinstance(data, dict):
        raise _FieldError("", f"the top level must be a mapping with keys {', '.join(TOP_KEYS)}, got {_type_name(data)}")
    _check_keys(data, TOP_KEYS, "", TOP_REQUIRED)
    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise _FieldError("name", f"expected a non-empty string, got {_type_name(name)} {name!r}")
    time_limit = _number(data["time_limit"], "time_limit", positive=True)
    defaults = _mapping(data.get("defaults"), "defaults")
    for k in defaults:
        if not isinstance(k, str) or k not in DEFAULT_KEYS:
            close = difflib.get_close_matches(str(k), DEFAULT_KEYS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            if k in ("start", "goal"):
                hint = " (start and goal are per robot)"
            raise _FieldError(f"defaults.{k}", f"unknown key{hint}; allowed keys: {', '.join(DEFAULT_KEYS)}")
    _check_defaults(defaults)
    robots_raw = data["robots"]
    if not isinstance(robots_raw, list) or not robots_raw:
        raise _FieldError("robots", f"expected a non-empty list of robots, got {_type_name(robots_raw)} {robots_raw!r}")
    robots = [_robot(r, defaults, f"robots[{i}]") for i, r in enumerate(robots_raw)]
    obst = _mapping(data.get("obstacles"), "obstacles")
    _check_keys(obst, OBSTACLE_KEYS, "obstacles")
    segments = [_vec(s, 4, f"obstacles.segments[{k}]") for k, s in enumerate(_list(obst.get("segments"), "obstacles.segments"))]
    circles = []
    for k, c in enumerate(_list(obst.get("circles"), "obstacles.circles")):
        x, y, r = _vec(c, 3, f"obstacles.circles[{k}]")
        if r <= 0:
            raise _FieldError(f"obstacles.circles[{k}][2]", f"radius must be > 0, got {r}")
        circles.append((x, y, r))
    polygons = []
    for k, p in enumerate(_list(obst.get("polygons"), "obstacles.polygons")):
        verts = _list(p, f"obstacles.polygons[{k}]", allow_none=False)
        if len(verts) < 3:
            raise _FieldError(f"obstacles.polygons[{k}]", f"a polygon needs at least 3 vertices [x, y], got {len(verts)}")
        polygons.append([_vec(v, 2, f"obstacles.polygons[{k}][{j}]") for j, v in enumerate(verts)])
    sc = Scenario(name=name, robots=robots, segments=np.array(segments).reshape(-1, 4),
                  circles=np.array(circles).reshape(-1, 3), polygons=polygons, time_limit=time_limit)
    sc.validate()
    check_goals_apart(sc)
    return sc


def check_goals_apart(scenario: Scenario) -> None:
    """Raise ScenarioError if two goals are so close that the two robots could not both stand
    on them (centres <= the sum of their bounding radii): in evaluation an arrived robot stays
    on its goal, so such a layout could never be completed."""
    goals = np.array([r.goal for r in scenario.robots], dtype=np.float64)
    bound = np.array([r.bounding_radius() for r in scenario.robots])
    d = np.hypot(goals[:, None, 0] - goals[None, :, 0], goals[:, None, 1] - goals[None, :, 1])
    bad = np.argwhere(np.triu(d <= bound[:, None] + bound[None, :], k=1))
    if len(bad):
        i, j = (int(v) for v in bad[0])
        raise ScenarioError(
            f"robots[{j}].goal: overlaps robots[{i}].goal (centres {d[i, j]:.3f} m apart, "
            f"footprints need > {bound[i] + bound[j]:.3f} m); two robots cannot both arrive"
        )


def load_scenario_file(path: Union[str, os.PathLike]) -> Scenario:
    """Read and validate a YAML scenario file.

    Raises:
        ScenarioError: unreadable file, YAML syntax error, missing / unknown / mistyped field or
            an invalid layout; the message is ``"<file name>: <field path>: <problem>"``.
    """
    path = Path(path)
    fname = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{fname}: file not found ({path})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{fname}: cannot read the file: {exc}") from None
    yaml = _yaml()
    try:
        data = yaml.load(text, Loader=_loader_class())
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = exc.problem or exc.context or str(exc)
        raise ScenarioError(f"{fname}: YAML syntax error{where}: {problem}") from None
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{fname}: YAML syntax error: {exc}") from None
    try:
        return _from_dict(data)
    except _FieldError as exc:
        raise ScenarioError(f"{fname}: {exc}") from None
    except ScenarioError as exc:  # from Scenario.validate(): field path already in the message
        raise ScenarioError(f"{fname}: {exc}") from None


# ----------------------------------------------------------------------------- saving
def _f(x) -> Union[float, int]:
    x = float(x) + 0.0  # numpy scalars -> float; -0.0 -> 0.0
    return x


def scenario_to_dict(scenario: Scenario) -> dict:
    """Plain-Python (YAML-ready) form of ``scenario``; the inverse of :func:`scenario_from_dict`.

    Only fields that matter are written: a disc's radius goes to ``defaults`` when every robot
    is a disc of the same radius; ``noncooperative`` / ``speed`` only for non-cooperative robots;
    empty obstacle lists are left out.
    """
    robots = scenario.robots
    radii = {float(r.radius) for r in robots if r.shape == "disc"}
    common = len(radii) == 1 and all(r.shape == "disc" for r in robots)
    out: dict[str, Any] = {"name": scenario.name, "time_limit": _f(scenario.time_limit)}
    if common:
        out["defaults"] = _FlowMap(radius=_f(next(iter(radii))))
    rows = []
    for r in robots:
        d = _FlowMap(start=_Flow(_f(v) for v in r.start), goal=_Flow(_f(v) for v in r.goal))
        if r.shape != "disc":
            d["shape"] = r.shape
        if r.shape == "disc" and not common:
            d["radius"] = _f(r.radius)
        elif r.shape == "rect":
            d["size"] = _Flow(_f(v) for v in r.size)
        elif r.shape == "polygon":
            d["vertices"] = _Flow(_Flow(_f(c) for c in v) for v in r.vertices)
        if r.noncooperative:
            d["noncooperative"] = True
            d["speed"] = _f(r.speed)
        rows.append(d)
    out["robots"] = rows
    obst: dict[str, Any] = {}
    if len(scenario.segments):
        obst["segments"] = [_Flow(_f(v) for v in s) for s in scenario.segments]
    if len(scenario.circles):
        obst["circles"] = [_Flow(_f(v) for v in c) for c in scenario.circles]
    if scenario.polygons:
        obst["polygons"] = [_Flow(_Flow(_f(c) for c in v) for v in p) for p in scenario.polygons]
    if obst:
        out["obstacles"] = obst
    return out


def _plain(obj):
    """_Flow / _FlowMap -> list / dict (for comparisons)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_plain(v) for v in obj]
    return obj


def save_scenario_file(scenario: Scenario, path: Union[str, os.PathLike], header: Optional[str] = None) -> Path:
    """Validate ``scenario`` and write it as YAML (one robot per line); returns the path.

    Floats are written with Python's shortest round-trip repr, so loading the file gives back
    exactly the same numbers. ``header`` is written as ``#`` comment lines at the top.
    """
    scenario.validate()
    check_goals_apart(scenario)
    path = Path(path)
    text = _yaml().dump(scenario_to_dict(scenario), Dumper=_dumper_class(), sort_keys=False,
                        default_flow_style=False, width=10_000, allow_unicode=True)
    if header:
        text = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines()) + text
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


# ----------------------------------------------------------------------------- resolving
class FileScenarioGenerator:
    """Generator of a fixed layout (e.g. from a YAML file): each call returns a deep copy whose
    start poses got N(0, jitter^2) noise (x, y [m], theta [rad]); ``jitter=0`` returns it exactly.

    Attributes:
        scenario: the fixed layout.
        jitter: start noise std (m and rad).
        source: where the layout came from (file path), for messages.
    """

    def __init__(self, scenario: Scenario, jitter: float, source: str = ""):
        from drl_maca.sim.scenarios import _check_jitter

        self.scenario = scenario.validate()
        self.jitter = _check_jitter(jitter)
        self.source = source
        self.name = scenario.name
        self.num_robots = scenario.num_robots

    def __call__(self, rng) -> Scenario:
        from drl_maca.sim.scenarios import apply_jitter

        if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
            rng = np.random.default_rng(int(rng))
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"{self.name}: expected a numpy.random.Generator (or an int seed), got {type(rng).__name__}")
        return apply_jitter(self.scenario, rng, self.jitter).validate()

    def __repr__(self) -> str:
        return f"FileScenarioGenerator({self.source or self.name!r}, jitter={self.jitter})"


def _as_file(spec) -> Optional[Path]:
    if isinstance(spec, os.PathLike):
        return Path(spec)
    s = str(spec)
    if s.endswith((".yaml", ".yml")) or os.sep in s or "/" in s:
        p = Path(s)
        if not p.exists() and not p.is_absolute() and p.parent == Path("."):
            try:  # a bare file name: look in the package's config/scenarios/
                from drl_maca.paths import scenarios_dir

                cand = scenarios_dir() / p
                if cand.exists():
                    return cand
            except (ImportError, FileNotFoundError):
                pass
        return p
    return None


def resolve_scenario(spec: Union[str, os.PathLike], num_robots: Optional[int] = None, **kw) -> ScenarioGenerator:
    """A generator for ``spec``: a registry name (see ``drl_maca.sim.scenarios.SCENARIOS``) or a
    path to a ``.yaml`` scenario file (a bare file name is also looked up in the package's
    ``config/scenarios/``).

    For a file the only option is ``jitter`` (start noise std, default 0.01 as for the built-in
    evaluation scenarios; 0 = exact); ``num_robots`` must be None or the file's robot count.
    """
    from drl_maca.sim import scenarios as reg

    if not isinstance(spec, os.PathLike) and str(spec) in reg.SCENARIOS:
        return reg.get_generator(str(spec), num_robots, **kw)
    path = _as_file(spec)
    if path is None:
        raise ValueError(
            f"unknown scenario {str(spec)!r}: not a registered name ({', '.join(reg.SCENARIOS)}) "
            "and not a .yaml scenario file"
        )
    jitter = kw.pop("jitter", reg.DEFAULT_JITTER)
    if kw:
        raise ValueError(f"scenario file {path.name}: options {', '.join(map(repr, kw))} do not apply to a file (only jitter)")
    sc = load_scenario_file(path)
    if num_robots is not None and num_robots != sc.num_robots:
        raise ValueError(f"scenario file {path.name} has {sc.num_robots} robots; num_robots={num_robots} does not match")
    return FileScenarioGenerator(sc, jitter, str(path))


def export_builtin(directory: Union[str, os.PathLike]) -> list:
    """Write every built-in fixed layout (evaluation and generalization scenarios at their
    default sizes, ``jitter=0``) as ``<directory>/<stem>.yaml``; returns the paths written."""
    from drl_maca.sim import scenarios as reg

    directory = Path(directory)
    written = []
    for stem, name, kwargs in reg.BUILTIN_FILES:
        sc = reg.get_generator(name, jitter=0.0, **kwargs)(np.random.default_rng(0))
        args = "".join(f", {k}={v!r}" for k, v in kwargs.items())
        header = (f"{sc.name}: {reg.SCENARIO_KIND[name]} scenario, {sc.num_robots} robots.\n"
                  f"Generated by drl_maca.sim.scenario_io.export_builtin from "
                  f"get_generator({name!r}{args}, jitter=0); do not edit by hand.\n"
                  "Format: config/scenarios/README.md")
        written.append(save_scenario_file(sc, directory / f"{stem}.yaml", header=header))
    return written
