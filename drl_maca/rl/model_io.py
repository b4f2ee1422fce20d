"""Model directory format ``drl_maca.model/1``: safetensors weights + a JSON description.

A model directory holds exactly two files:

``model.safetensors``
    every tensor: ``policy.<name>`` (the :class:`~drl_maca.rl.network.PolicyNet` state dict,
    float32), ``value.<name>`` (the :class:`~drl_maca.rl.network.ValueNet`, optional) and
    ``normalizer.<name>`` (the :class:`~drl_maca.rl.normalizer.ObsNormalizer` statistics,
    float64).
``model.json``
    ``{"format": "drl_maca.model/1", "architecture": {...}, "action_bounds": {...},
    "laser": {...}, "normalizer": {...}, "weights": {"file", "bytes", "sha256"},
    "training": <meta given to save_model>, "saved_utc": ..., "software": {...}}``

Both files are written atomically (temporary file in the same directory, fsync, ``os.replace``),
weights first, so a reader sees either the old or the new version of each file; a crash between
the two replacements leaves a checksum mismatch that :func:`load_model` reports.

Loading never unpickles anything: the weights are parsed by safetensors only, after checking
that the file starts like a safetensors file, has the recorded size and the recorded SHA-256.
Every problem raises :class:`ModelFormatError` (a ``ValueError``) whose message names the file
and what is wrong.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import math
import os
import struct
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from .network import PolicyNet, ValueNet
from .normalizer import ObsNormalizer

FORMAT = "drl_maca.model/1"
WEIGHTS_FILE = "model.safetensors"
JSON_FILE = "model.json"
#: Largest safetensors JSON header accepted (the real one is a few KiB).
_MAX_HEADER = 16 * 1024 * 1024


class ModelFormatError(ValueError):
    """A model directory is missing, corrupted, or not in the ``drl_maca.model/1`` format."""


@dataclass
class LoadedModel:
    """Everything :func:`load_model` restores.

    Attributes:
        policy: the policy network (CPU / ``map_location``, eval mode).
        value: the value network, or None when the model was saved without one.
        normalizer: the observation normaliser with the saved statistics (not frozen; freeze
            it for inference).
        meta: the ``meta`` dict given to :func:`save_model` (stored under ``"training"``).
        path: the model directory.
        info: the whole parsed ``model.json`` (architecture, laser, action bounds, ...).
    """

    policy: PolicyNet
    value: Optional[ValueNet]
    normalizer: ObsNormalizer
    meta: dict
    path: Path
    info: dict

    @property
    def laser(self) -> dict:
        """Laser description the policy was trained with (beams, fov_rad, range_max, offset)."""
        return dict(self.info.get("laser", {}))


# ---------------------------------------------------------------------------- helpers
def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (Path, os.PathLike)):
        return os.fspath(obj)
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same directory + os.replace."""
    # os.open with mode 0o666 honours the umask (tempfile.mkstemp would force 0600).
    tmp = str(path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # directory fsync unsupported (some filesystems): replacement still atomic
        pass


def _default_laser(num_beams: int) -> dict:
    """Laser description from the simulator's defaults (paper values if it is unavailable)."""
    laser = {"beams": int(num_beams), "fov_rad": math.pi, "range_max": 4.0, "offset": None}
    try:
        from drl_maca.sim import SimConfig  # noqa: WPS433 (optional, lead's module)

        cfg = SimConfig()
        for key, names in (("beams", ("num_beams", "beams", "laser_beams")),
                           ("fov_rad", ("fov", "fov_rad", "laser_fov")),
                           ("range_max", ("range_max", "max_range", "laser_range")),
                           ("offset", ("laser_offset", "offset"))):
            for n in names:
                if hasattr(cfg, n):
                    laser[key] = float(getattr(cfg, n)) if key != "beams" else int(getattr(cfg, n))
                    break
    except Exception:  # simulator not importable: keep the paper's figures
        pass
    # ROS LaserScan convention of the simulator: beam 0 at -fov/2 (right), last at +fov/2.
    laser["angle_min"] = -0.5 * laser["fov_rad"]
    laser["angle_increment"] = laser["fov_rad"] / max(laser["beams"] - 1, 1)
    return laser


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# ---------------------------------------------------------------------------- save
def save_model(directory, policy: PolicyNet, value: Optional[ValueNet],
               normalizer: ObsNormalizer, meta: dict, laser: Optional[dict] = None) -> None:
    """Write ``directory/model.safetensors`` and ``directory/model.json`` atomically.

    Args:
        directory: created if needed; existing model files are replaced.
        policy: the policy network.
        value: the value network, or None (e.g. an exported inference-only model).
        normalizer: the observation normaliser.
        meta: training metadata (config, robot_steps, wall_time_s, iterations, git_commit,
            machine, ...); must be JSON-serialisable (numpy scalars, paths, dataclasses are
            converted). Stored verbatim under ``"training"``.
        laser: laser description ``{"beams", "fov_rad", "range_max", "offset"}``; default
            ``meta["laser"]`` if present, else the simulator's ``SimConfig()`` defaults.

    Raises:
        ValueError: inconsistent dimensions, non-finite weights, or unserialisable meta.
    """
    from safetensors.torch import save as st_save

    if not isinstance(policy, PolicyNet):
        raise ValueError(f"policy must be a PolicyNet, got {type(policy).__name__}")
    if value is not None and not isinstance(value, ValueNet):
        raise ValueError(f"value must be a ValueNet or None, got {type(value).__name__}")
    if not isinstance(normalizer, ObsNormalizer):
        raise ValueError(f"normalizer must be an ObsNormalizer, got {type(normalizer).__name__}")
    if not isinstance(meta, dict):
        raise ValueError(f"meta must be a dict, got {type(meta).__name__}")
    dims = (policy.num_beams, policy.frames)
    if (normalizer.num_beams, normalizer.frames) != dims:
        raise ValueError(f"normaliser is for (beams, frames) = "
                         f"{(normalizer.num_beams, normalizer.frames)} but the policy for {dims}")
    if value is not None and (value.num_beams, value.frames) != dims:
        raise ValueError(f"value net is for (beams, frames) = {(value.num_beams, value.frames)} "
                         f"but the policy for {dims}")
    inverse = normalizer.inverse_floor is not None
    for name, net in (("policy", policy), ("value net", value)):
        if net is not None and net.inverse != inverse:
            raise ValueError(f"the {name} {'takes' if net.inverse else 'does not take'} inverse-range "
                             f"channels but the normaliser {'gives' if inverse else 'does not give'} them "
                             f"(inverse_floor {normalizer.inverse_floor})")

    tensors = {}
    for prefix, net in (("policy", policy), ("value", value)):
        if net is None:
            continue
        for name, t in net.state_dict().items():
            t = t.detach().to("cpu", torch.float32).contiguous().clone()
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"refusing to save {prefix}.{name}: it contains NaN/inf")
            tensors[f"{prefix}.{name}"] = t
    for name, a in normalizer.state_dict().items():
        tensors[f"normalizer.{name}"] = torch.from_numpy(np.ascontiguousarray(a, np.float64))

    if laser is None:
        laser = meta.get("laser") if isinstance(meta.get("laser"), dict) else None
    laser = dict(laser) if laser is not None else _default_laser(policy.num_beams)
    if int(laser.get("beams", policy.num_beams)) != policy.num_beams:
        raise ValueError(f"laser beams {laser.get('beams')} != policy num_beams "
                         f"{policy.num_beams}")

    data = st_save(tensors, metadata={"format": FORMAT})
    arch = policy.architecture()
    arch["value_net"] = value.architecture() if value is not None else None
    info = {
        "format": FORMAT,
        "architecture": arch,
        "action_bounds": {"v": [0.0, policy.v_max], "w": [-policy.w_max, policy.w_max]},
        "laser": laser,
        "normalizer": normalizer.config(),
        "weights": {"file": WEIGHTS_FILE, "bytes": len(data), "sha256": _sha256(data)},
        "training": meta,
        "saved_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "software": {"torch": torch.__version__, "numpy": np.__version__},
    }
    try:
        text = json.dumps(info, indent=2, default=_json_default)
    except (TypeError, ValueError) as e:
        raise ValueError(f"meta is not JSON-serialisable: {e}") from e

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    _atomic_write(d / WEIGHTS_FILE, data)
    _atomic_write(d / JSON_FILE, (text + "\n").encode("utf-8"))


# ---------------------------------------------------------------------------- load
def model_exists(directory) -> bool:
    """True if ``directory`` holds both model files (cheap; no validation)."""
    d = Path(directory)
    return (d / JSON_FILE).is_file() and (d / WEIGHTS_FILE).is_file()


def _sniff_weights(path: Path, raw: bytes) -> None:
    """Reject anything that does not start like a safetensors file, before parsing it."""
    if raw[:1] == b"\x80" or raw[:2] == b"PK":
        kind = "a pickle" if raw[:1] == b"\x80" else "a zip (torch.save)"
        raise ModelFormatError(
            f"{path} is {kind} file, not safetensors; drl_maca never loads pickled weights. "
            "Re-save the model with drl_maca.rl.model_io.save_model")
    if len(raw) < 10:
        raise ModelFormatError(f"{path} is truncated ({len(raw)} bytes): not a safetensors file")
    (hlen,) = struct.unpack("<Q", raw[:8])
    if hlen < 2 or hlen > _MAX_HEADER or raw[8:9] != b"{":
        raise ModelFormatError(f"{path} is not a safetensors file (bad header; corrupted?)")
    if 8 + hlen > len(raw):
        raise ModelFormatError(f"{path} is truncated: its header needs {8 + hlen} bytes, the file "
                               f"has {len(raw)}")


def _arch_int(arch: dict, key: str, jpath: Path) -> int:
    v = arch.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ModelFormatError(f"{jpath}: architecture.{key} must be a positive integer, got {v!r}")
    return v


def _arch_float(arch: dict, key: str, jpath: Path) -> float:
    v = arch.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ModelFormatError(f"{jpath}: architecture.{key} must be a positive number, got {v!r}")
    return float(v)


def _load_net_state(net: torch.nn.Module, prefix: str, tensors: dict, wpath: Path) -> None:
    expected = net.state_dict()
    state = {}
    missing = []
    for name, ref in expected.items():
        key = f"{prefix}.{name}"
        if key not in tensors:
            missing.append(key)
            continue
        t = tensors[key]
        if tuple(t.shape) != tuple(ref.shape):
            raise ModelFormatError(f"{wpath}: tensor {key} has shape {tuple(t.shape)}, the "
                                   f"architecture in model.json needs {tuple(ref.shape)}")
        if t.dtype != ref.dtype:
            raise ModelFormatError(f"{wpath}: tensor {key} has dtype {t.dtype}, expected "
                                   f"{ref.dtype}")
        if not bool(torch.isfinite(t).all()):
            raise ModelFormatError(f"{wpath}: tensor {key} contains NaN/inf weights")
        state[name] = t
    if missing:
        raise ModelFormatError(f"{wpath}: missing tensors {missing}")
    net.load_state_dict(state, strict=True)


def load_model(directory, map_location="cpu") -> LoadedModel:
    """Load and validate a model directory written by :func:`save_model`.

    Raises:
        ModelFormatError: missing directory/file, invalid JSON, unsupported format version,
            non-safetensors / truncated / corrupted weights, checksum mismatch, missing or
            unexpected tensors, shape or dtype mismatch with the architecture, NaN weights.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load as st_load

    d = Path(directory)
    if not d.exists():
        raise ModelFormatError(f"model directory {d} does not exist (train one with "
                               "`drl-maca train` or pass the right path)")
    if not d.is_dir():
        raise ModelFormatError(f"{d} is not a directory; a model is a directory holding "
                               f"{JSON_FILE} and {WEIGHTS_FILE}")
    jpath, wpath = d / JSON_FILE, d / WEIGHTS_FILE
    for p in (jpath, wpath):
        if not p.is_file():
            raise ModelFormatError(f"{p} is missing: {d} is not a complete drl_maca model")
    try:
        info = json.loads(jpath.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelFormatError(f"{jpath} is not valid JSON: {e}") from e
    if not isinstance(info, dict):
        raise ModelFormatError(f"{jpath} must hold a JSON object, got {type(info).__name__}")
    fmt = info.get("format")
    if fmt != FORMAT:
        raise ModelFormatError(f"{jpath}: format {fmt!r} is not supported (this drl_maca reads "
                               f"{FORMAT!r})")
    for key in ("architecture", "weights", "normalizer"):
        if not isinstance(info.get(key), dict):
            raise ModelFormatError(f"{jpath}: missing or invalid {key!r} section")

    raw = wpath.read_bytes()
    _sniff_weights(wpath, raw)
    wmeta = info["weights"]
    if wmeta.get("bytes") != len(raw):
        raise ModelFormatError(f"{wpath} has {len(raw)} bytes but {JSON_FILE} records "
                               f"{wmeta.get('bytes')!r} (truncated or replaced file)")
    digest = _sha256(raw)
    if wmeta.get("sha256") != digest:
        raise ModelFormatError(f"{wpath}: checksum mismatch (sha256 {digest} != recorded "
                               f"{wmeta.get('sha256')!r}); the file is corrupted or was "
                               "modified after saving")
    try:
        tensors = st_load(raw)
    except (SafetensorError, ValueError, RuntimeError) as e:
        raise ModelFormatError(f"{wpath} cannot be parsed as safetensors: {e}") from e

    arch = info["architecture"]
    num_beams = _arch_int(arch, "num_beams", jpath)
    frames = _arch_int(arch, "frames", jpath)
    v_max = _arch_float(arch, "v_max", jpath)
    w_max = _arch_float(arch, "w_max", jpath)
    inverse = arch.get("inverse_channels", False)
    ncfg = info["normalizer"]
    if inverse != (ncfg.get("inverse_floor") is not None):
        raise ModelFormatError(f"{jpath}: architecture.inverse_channels is {inverse!r} but "
                               f"normalizer.inverse_floor is {ncfg.get('inverse_floor')!r} (both or neither)")
    try:
        policy = PolicyNet(num_beams=num_beams, frames=frames, v_max=v_max, w_max=w_max,
                           init_log_std=arch.get("init_log_std", 0.0),
                           v_gain=arch.get("v_gain", 1.0), inverse=inverse, _skip_init=True)
    except ValueError as e:
        raise ModelFormatError(f"{jpath}: invalid architecture: {e}") from e
    for key in ("fc1", "fc2", "flatten"):
        ref = policy.architecture()[key]
        if arch.get(key, ref) != ref:
            raise ModelFormatError(f"{jpath}: architecture.{key} = {arch.get(key)!r}, this "
                                   f"drl_maca builds the paper's network with {ref}")
    _load_net_state(policy, "policy", tensors, wpath)
    value = None
    if arch.get("value_net") is not None or any(k.startswith("value.") for k in tensors):
        value = ValueNet(num_beams=num_beams, frames=frames, inverse=inverse, _skip_init=True)
        _load_net_state(value, "value", tensors, wpath)

    try:
        normalizer = ObsNormalizer(num_beams=num_beams, frames=frames,
                                   clip=ncfg.get("clip", 10.0), eps=ncfg.get("eps", 1e-8),
                                   min_std=ncfg.get("min_std", 1e-2),
                                   scan_granularity=ncfg.get("scan_granularity", "beam"),
                                   inverse_floor=ncfg.get("inverse_floor"))
    except (TypeError, ValueError) as e:
        raise ModelFormatError(f"{jpath}: invalid normalizer section: {e}") from e
    nstate = {k[len("normalizer."):]: v.numpy() for k, v in tensors.items()
              if k.startswith("normalizer.")}
    try:
        normalizer.load_state_dict(nstate)
    except ValueError as e:
        raise ModelFormatError(f"{wpath}: {e}") from e

    known = ({f"policy.{k}" for k in policy.state_dict()}
             | ({f"value.{k}" for k in value.state_dict()} if value is not None else set())
             | {f"normalizer.{k}" for k in nstate})
    unexpected = sorted(set(tensors) - known)
    if unexpected:
        raise ModelFormatError(f"{wpath}: unexpected tensors {unexpected}")

    policy.to(map_location).eval()
    if value is not None:
        value.to(map_location).eval()
    meta = info.get("training")
    return LoadedModel(policy=policy, value=value, normalizer=normalizer,
                       meta=meta if isinstance(meta, dict) else {}, path=d, info=info)
