"""Resume checkpoints of a training run: ``DIR/checkpoint.pt``, written atomically.

One file holds everything needed to continue a run exactly where it stopped:

* network weights, both Adam states, the KL coefficient beta, the observation normaliser;
* counters (iteration, robot-steps, wall time), the config, the stage;
* every random state: the action-noise and minibatch ``np.random.Generator`` bit-generator
  states, torch's global RNG, and the simulator's ``sim.rng``;
* the simulator's complete state (robot poses, current scenarios, step counters, the scan
  history...) and the collector's (current observation, running episode rewards), so that a
  resumed run continues the very episodes that were being driven and produces, bit for bit,
  what the uninterrupted run would have produced.

File format: ``torch.save`` of a dict of tensors and primitive containers only (numpy arrays
become tensors, generator states JSON strings), read back with ``torch.load(weights_only=True)``:
loading never runs pickled code. Writing goes to a temporary file in the same directory, is
fsynced, then ``os.replace``d over the old checkpoint, so a ``kill -9`` at any moment leaves
either the previous or the new checkpoint, never a torn one.

Simulator state: :func:`sim_state` uses ``sim.get_state()`` / ``sim.set_state()`` if the
simulator provides them; otherwise it snapshots the simulator object's attributes generically
(numpy arrays, numbers, strings, generators, ``Scenario`` / ``RobotSpec`` data classes, the
``Observation`` tuple and the ``WorldState`` arrays), skipping the configuration and the scenario
generators (rebuilt identically from the run's arguments). An attribute of any other type makes
the snapshot unavailable (``None``); the trainer then resumes by re-drawing every group from the
restored ``sim.rng`` (still a correct run, no longer bit-identical) and says so.
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

FORMAT = "drl_maca.checkpoint/1"
CHECKPOINT_FILE = "checkpoint.pt"
#: Simulator attributes never stored: rebuilt from the run's arguments.
SIM_SKIP = ("config", "_sources")


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupted or from an incompatible run; the message says which."""


# ---------------------------------------------------------------------------- rng states
def rng_state(rng: np.random.Generator) -> str:
    """JSON text of a Generator's bit-generator state (exact, pickle-free)."""
    return json.dumps(rng.bit_generator.state)


def set_rng_state(rng: np.random.Generator, text: str) -> None:
    """Restore a state written by :func:`rng_state` into ``rng`` (same bit generator)."""
    state = json.loads(text)
    if state.get("bit_generator") != type(rng.bit_generator).__name__:
        raise CheckpointError(f"generator state is for {state.get('bit_generator')}, "
                              f"not {type(rng.bit_generator).__name__}")
    rng.bit_generator.state = state


def new_rng_from_state(text: str) -> np.random.Generator:
    """A fresh Generator with the state written by :func:`rng_state`."""
    state = json.loads(text)
    bg = getattr(np.random, state["bit_generator"])()
    bg.state = state
    return np.random.Generator(bg)


# ---------------------------------------------------------------------------- tree codec
class _Unsupported(TypeError):
    pass


@dataclasses.dataclass
class _ObjAttrs:
    """Decoded attributes of a plain object (e.g. ``WorldState``) to set on an existing one."""

    name: str
    attrs: dict


def _dataclass_types():
    from drl_maca.sim.scenario import RobotSpec, Scenario

    return {"Scenario": Scenario, "RobotSpec": RobotSpec}


def encode(obj: Any, where: str = "value") -> Any:
    """Tensors / primitives / dict / list for ``obj``; raises TypeError for unknown types."""
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, np.generic):
        return {"__npscalar__": str(obj.dtype), "v": obj.item()}
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise _Unsupported(f"{where}: object arrays cannot be stored")
        return {"__nd__": torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, torch.Tensor):
        return {"__t__": obj.detach().clone()}
    if isinstance(obj, np.random.Generator):
        return {"__rng__": rng_state(obj)}
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):  # NamedTuple (Observation)
        return {"__namedtuple__": type(obj).__name__,
                "v": [encode(x, f"{where}.{f}") for f, x in zip(obj._fields, obj)]}
    if isinstance(obj, tuple):
        return {"__tuple__": [encode(x, f"{where}[{i}]") for i, x in enumerate(obj)]}
    if isinstance(obj, list):
        return [encode(x, f"{where}[{i}]") for i, x in enumerate(obj)]
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str) or k.startswith("__"):
                raise _Unsupported(f"{where}: dict key {k!r} cannot be stored")
            out[k] = encode(v, f"{where}.{k}")
        return out
    if dataclasses.is_dataclass(obj) and type(obj).__name__ in _dataclass_types():
        return {"__dc__": type(obj).__name__,
                "v": {f.name: encode(getattr(obj, f.name), f"{where}.{f.name}")
                      for f in dataclasses.fields(obj)}}
    if type(obj).__name__ == "WorldState":
        return {"__obj__": "WorldState", "v": encode(dict(vars(obj)), where)}
    raise _Unsupported(f"{where}: objects of type {type(obj).__name__} cannot be stored")


def decode(obj: Any) -> Any:
    """Inverse of :func:`encode` (``__obj__`` entries come back as :class:`_ObjAttrs`, for the
    caller to apply to an existing object)."""
    if isinstance(obj, list):
        return [decode(x) for x in obj]
    if not isinstance(obj, dict):
        return obj
    if "__nd__" in obj:
        return obj["__nd__"].numpy().copy()
    if "__t__" in obj:
        return obj["__t__"]
    if "__npscalar__" in obj:
        return np.dtype(obj["__npscalar__"]).type(obj["v"])
    if "__rng__" in obj:
        return new_rng_from_state(obj["__rng__"])
    if "__tuple__" in obj:
        return tuple(decode(x) for x in obj["__tuple__"])
    if "__namedtuple__" in obj:
        name = obj["__namedtuple__"]
        if name != "Observation":
            raise CheckpointError(f"unknown named tuple {name!r} in checkpoint")
        from drl_maca.sim import Observation

        return Observation(*[decode(x) for x in obj["v"]])
    if "__dc__" in obj:
        types = _dataclass_types()
        if obj["__dc__"] not in types:
            raise CheckpointError(f"unknown data class {obj['__dc__']!r} in checkpoint")
        return types[obj["__dc__"]](**{k: decode(v) for k, v in obj["v"].items()})
    if "__obj__" in obj:
        return _ObjAttrs(obj["__obj__"], decode(obj["v"]))
    return {k: decode(v) for k, v in obj.items()}


# ---------------------------------------------------------------------------- simulator
def sim_state(sim) -> Optional[dict]:
    """Encoded complete simulator state, or None if it cannot be captured (module doc)."""
    if hasattr(sim, "get_state") and hasattr(sim, "set_state"):
        try:
            return {"api": encode(sim.get_state(), "sim.get_state()")}
        except _Unsupported:
            return None
    out = {}
    try:
        for k, v in vars(sim).items():
            if k in SIM_SKIP:
                continue
            out[k] = encode(v, f"sim.{k}")
    except _Unsupported:
        return None
    return {"attrs": out}


def restore_sim_state(sim, state: dict) -> None:
    """Apply :func:`sim_state` output to a simulator built with the same scenarios."""
    if "api" in state:
        sim.set_state(decode(state["api"]))
        return
    attrs = state["attrs"]
    for key in ("num_robots", "group_names", "num_groups"):
        if key in attrs and hasattr(sim, key) and decode(attrs[key]) != getattr(sim, key):
            raise CheckpointError(
                f"checkpoint simulator has {key} = {decode(attrs[key])!r} but this run's "
                f"simulator {getattr(sim, key)!r}: resume with the same --stage and scenarios")
    for k, enc in attrs.items():
        val = decode(enc)
        if isinstance(val, _ObjAttrs):
            target = getattr(sim, k)
            if type(target).__name__ != val.name:
                raise CheckpointError(f"checkpoint sim.{k} is a {val.name}, this simulator's a "
                                      f"{type(target).__name__}")
            for kk, vv in val.attrs.items():
                setattr(target, kk, vv)
        else:
            setattr(sim, k, val)


# ---------------------------------------------------------------------------- file i/o
def save_checkpoint(path, payload: dict) -> None:
    """``torch.save`` ``payload`` (tensors / primitives) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = dict(payload)
    payload["format"] = FORMAT
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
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
    except OSError:
        pass


def load_checkpoint(path) -> dict:
    """Read a checkpoint with ``weights_only=True``; CheckpointError if unreadable."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated / corrupted / not a torch file / disallowed types
        raise CheckpointError(f"{path}: cannot read the checkpoint ({type(exc).__name__}: "
                              f"{exc}); delete it to start over") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        fmt = data.get("format") if isinstance(data, dict) else None
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint (format {fmt!r})")
    return data


def array_dict_to_tensors(d: dict) -> dict:
    return {k: torch.from_numpy(np.ascontiguousarray(v).copy()) for k, v in d.items()}


def tensor_dict_to_arrays(d: dict) -> dict:
    return {k: v.numpy().copy() for k, v in d.items()}
