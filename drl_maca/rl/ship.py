"""``drl-maca ship-model RUN_DIR DEST``: the deployable copy of a training run's model.

Writes ``DEST/model.safetensors`` + ``DEST/model.json`` with the policy and its observation
normaliser only (the value network is needed to continue training, not to drive: without it a
model is half the size, ~4.3 MB), and copies the run's ``progress.csv`` (the training curve)
next to them. The training metadata of model.json (configuration, robot-steps, wall time,
machine, git commit) is kept verbatim, plus ``shipped_from`` (the run directory) and
``lineage``: the chain of ``--init`` models this one was trained from (read from their
model.json files), newest first, each with stage, iterations, robot-steps and wall time, and
``lineage_total`` (the sums from scratch) when the chain reaches a run trained from scratch;
the ancestors' curves are copied as ``progress_<run directory name>.csv``. Use
``RUN_DIR/model`` itself to continue training (``--init``), it keeps the value network::

    drl-maca ship-model runs/stage2 models/stage2
    drl-maca ship-model runs/stage2/snapshots/it000400 models/stage2   # a --snapshot-every model
    drl-maca ship-model runs/stage2/snapshots/it000400 models/stage2 \
        --average runs/stage2/snapshots/it000{100,200,300}              # a weight average

``--average MODEL ...`` ships the uniform mean of the policy weights of RUN_DIR's model and
these models (stochastic weight averaging, Izmailov et al. 2018; snapshots of one run at a
small step lie in one basin): the same architecture, no later iteration than RUN_DIR's (which
gives the normaliser, the metadata, the lineage and the curve), listed in ``averaged_with``.
No training is added: robot-steps and wall time stay RUN_DIR's.

``--keep-value`` keeps RUN_DIR's value network in the copy (twice the size, ~8.6 MB), so that
a later run continued from the shipped model (``--init``) starts with the critic it was trained
with instead of a fresh one (not with ``--average``: the mean policy has no critic of its own).

``--laser-offset M`` ships the policy for a laser mounted ``M`` m ahead of the robot centre
(``laser.offset`` of model.json, where the evaluation and ``drl-maca fleet`` put the simulated
laser) instead of where it was trained; ``laser_moved`` records both, the training config
keeps the training value. The fifth release of models/stage2 was the fourth's policy with its
laser moved from 0.08 m to 0.04 m ahead of the centre (README, "Session 11")::

    drl-maca ship-model runs/stage2m runs/shipped/stage2 --keep-value --laser-offset 0.04
    drl-maca ship-model models/stage2 models/stage2 --keep-value --laser-offset 0.04  # in place

``--v-gain G`` ships the policy with ``PolicyNet.v_gain`` G (its mean v is
``sigmoid(x) * G * v_max``, clipped to v_max) instead of the gain it was trained with;
``v_gain_changed`` records both (``PPOConfig.v_gain`` trains with a gain)::

    drl-maca ship-model models/stage2 runs/shipped/stage2_g1.05 --keep-value --v-gain 1.05

RUN_DIR may also be a shipped model (a directory holding model.json itself, like
models/stage2): it is shipped again with the lineage, totals and curves it records.
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Optional, Sequence


def lineage(meta: dict) -> tuple:
    """``(links, total)``: this model's own training entry then one per ``init_model``
    ancestor (``{"model", "stage", "iterations", "robot_steps", "wall_time_s"}``; an ancestor
    whose model.json cannot be read is listed with ``"missing": true`` and ends the chain, as
    does a cycle; an ancestor that is itself a shipped model contributes the chain recorded
    in its model.json); ``total`` sums robot-steps and wall time when the chain ends in a
    from-scratch run, else None."""
    import json

    def entry(model, m):
        return {"model": model, "stage": m.get("stage"), "iterations": m.get("iterations"),
                "robot_steps": m.get("robot_steps"), "wall_time_s": m.get("wall_time_s")}

    links = [entry(meta.get("shipped_from"), meta)]
    cur, seen = meta, set()
    while cur.get("init_model"):
        path = Path(cur["init_model"])
        if path.resolve() in seen:
            return links, None
        seen.add(path.resolve())
        try:
            cur = json.loads((path / "model.json").read_text())["training"]
        except (OSError, ValueError, KeyError, TypeError):
            links.append({"model": str(path), "missing": True})
            return links, None
        links.append(entry(str(path), cur))
        if isinstance(cur.get("lineage"), list) and cur["lineage"]:
            # a shipped model (e.g. models/stage2 as --init) carries its own chain, whose run
            # directories may not exist on this machine: take it as recorded
            links[-1]["shipped_from"] = cur.get("shipped_from")
            links.extend(cur["lineage"][1:])
            if cur.get("lineage_total") is None:
                return links, None
            break
    try:
        total = {"robot_steps": int(sum(x["robot_steps"] for x in links)),
                 "wall_time_s": float(sum(x["wall_time_s"] for x in links)),
                 "runs": len(links)}
    except TypeError:  # a run without robot_steps / wall_time_s
        total = None
    return links, total


def average_policies(policy, others: Sequence) -> None:
    """Set ``policy``'s parameters to the uniform mean of its own and those of ``others``
    (PolicyNets of the same architecture; a ValueError names the first mismatch)."""
    own = policy.state_dict()
    dicts = [o.state_dict() for o in others]
    for i, d in enumerate(dicts):
        if d.keys() != own.keys() or any(d[k].shape != t.shape for k, t in own.items()):
            raise ValueError(f"--average: model {i + 1} has another architecture than RUN_DIR's "
                             "(average snapshots of one run only)")
    mean = {k: (t.double() + sum(d[k].double() for d in dicts)) / (1 + len(dicts))
            for k, t in own.items()}
    policy.load_state_dict({k: v.to(own[k].dtype) for k, v in mean.items()})


def ship(run_dir, dest, average: Sequence = (), keep_value: bool = False,
         laser_offset: Optional[float] = None, v_gain: Optional[float] = None) -> Path:
    from drl_maca.rl.model_io import load_model, save_model
    from drl_maca.rl.network import check_v_gain
    from drl_maca.sim import SimConfig

    run_dir, dest = Path(run_dir), Path(dest)
    # a snapshot (drl-maca train --snapshot-every: RUN/snapshots/itNNNNNN), a run's model/, or
    # a shipped model (model.json in RUN_DIR itself, no model/ below it)
    snapshot = run_dir.parent.name == "snapshots" and (run_dir / "model.json").is_file()
    shipped = (not snapshot and (run_dir / "model.json").is_file()
               and not (run_dir / "model").is_dir())
    if laser_offset is not None:
        try:  # the simulator's rule for a mount
            SimConfig(laser_offset=float(laser_offset))
        except ValueError as exc:
            raise ValueError(f"--laser-offset: {exc}") from None
    if v_gain is not None:
        try:
            v_gain = check_v_gain(v_gain)
        except ValueError as exc:
            raise ValueError(f"--v-gain: {exc}") from None
    if shipped:
        src, run = run_dir, run_dir
    else:
        src, run = (run_dir, run_dir.parents[1]) if snapshot else (run_dir / "model", run_dir)
    if keep_value and average:
        raise ValueError("--keep-value and --average: an averaged policy has no value network "
                         "of its own; ship it without --keep-value")
    m = load_model(src)
    if keep_value and m.value is None:
        raise ValueError(f"--keep-value: {src} has no value network")
    meta = dict(m.meta)
    reship = shipped and "lineage" in meta  # shipped before: its chain and curves as recorded
    meta["reshipped_from" if reship else "shipped_from"] = str(run_dir)
    if average:
        others = [load_model(a) for a in average]
        for a, o in zip(average, others):
            if (o.meta.get("iterations") or 0) > (meta.get("iterations") or 0):
                raise ValueError(f"--average: {a} is at iteration {o.meta.get('iterations')}, "
                                 f"after RUN_DIR's {meta.get('iterations')}; give the latest "
                                 "model as RUN_DIR")
        average_policies(m.policy, [o.policy for o in others])
        meta["averaged_with"] = [str(a) for a in average]
    meta["value_net_dropped"] = not keep_value
    laser = dict(m.laser) if m.laser else None
    if laser_offset is not None:
        from drl_maca.rl.model_io import _default_laser

        laser = laser or _default_laser(m.policy.num_beams)
        moved = meta.get("laser_moved") or {"trained_offset": laser.get("offset")}
        meta["laser_moved"] = {**moved, "offset": float(laser_offset)}
        laser["offset"] = float(laser_offset)
    if v_gain is not None:
        changed = meta.get("v_gain_changed") or {"trained_v_gain": m.policy.v_gain}
        meta["v_gain_changed"] = {**changed, "v_gain": v_gain}
        m.policy.v_gain = v_gain
    if not reship:
        meta["lineage"], meta["lineage_total"] = lineage(meta)
    save_model(dest, m.policy, m.value if keep_value else None, m.normalizer, meta, laser=laser)
    elsewhere = dest.resolve() != run_dir.resolve()
    if elsewhere:  # a model shipped there before: its curves are not this one's
        for stale in dest.glob("progress*.csv"):
            stale.unlink()
    if reship:
        if elsewhere:
            for curve in sorted(run_dir.glob("progress*.csv")):
                shutil.copy2(curve, dest / curve.name)
        return dest
    _copy_curve(run / "progress.csv", dest / "progress.csv",
                (meta.get("iterations") or 0) if snapshot else None)
    # the curves of the --init ancestors: progress_<their run directory>.csv
    for link in meta["lineage"][1:]:
        if link.get("missing"):
            break
        model = Path(link["model"])
        if (model / "progress.csv").is_file():  # a shipped copy or a distilled model's directory
            origin = Path(link.get("shipped_from") or model)  # a run, or RUN/snapshots/itN
            name = origin.parents[1].name if origin.parent.name == "snapshots" else origin.name
            shutil.copy2(model / "progress.csv", dest / f"progress_{name}.csv")
            if "shipped_from" not in link:  # not shipped (drl-maca distill's output): go on
                continue
            for curve in sorted(model.glob("progress_*.csv")):  # the curves it carries
                shutil.copy2(curve, dest / curve.name)
            break
        in_snapshots = model.parent.name == "snapshots"  # RUN/snapshots/itN: RUN's curve up to N
        anc = model.parents[1] if in_snapshots else model.parent
        _copy_curve(anc / "progress.csv", dest / f"progress_{anc.name}.csv",
                    (link.get("iterations") or 0) if in_snapshots else None)
    return dest


def _copy_curve(src: Path, dst: Path, upto=None) -> None:
    """Copy the training curve ``src`` to ``dst`` if it exists, with ``upto`` only the rows of
    iterations <= upto (a snapshot's part of its run)."""
    if not src.is_file():
        return
    if upto is None:
        shutil.copy2(src, dst)
        return
    lines = src.read_text(encoding="utf-8").splitlines(keepends=True)
    first = [ln.split(",", 1)[0].strip() for ln in lines[1:]]
    keep = [ln for ln, it in zip(lines[1:], first) if it.isdigit() and int(it) <= int(upto)]
    dst.write_text("".join(lines[:1] + keep), encoding="utf-8")


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="drl-maca ship-model", description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", help="training run directory (holds model/ and progress.csv), "
                                    "or one of its snapshots (RUN/snapshots/itNNNNNN)")
    ap.add_argument("dest", help="destination model directory, e.g. models/stage2")
    ap.add_argument("--average", nargs="+", default=(), metavar="MODEL",
                    help="ship the mean of the policy weights of RUN_DIR's model and these "
                         "models (earlier snapshots of the same run)")
    ap.add_argument("--keep-value", action="store_true",
                    help="keep the value network (to continue training from the shipped copy)")
    ap.add_argument("--laser-offset", type=float, default=None, metavar="M",
                    help="ship the policy for a laser M m ahead of the robot centre (model.json "
                         "laser.offset) instead of where it was trained (0: at the centre)")
    ap.add_argument("--v-gain", type=float, default=None, metavar="G",
                    help="ship the policy with mean v = sigmoid(x) * G * v_max (clipped to "
                         "v_max) instead of the gain it was trained with (1 = the paper)")
    args = ap.parse_args(list(argv) if argv is not None else None)
    from drl_maca.rl.model_io import ModelFormatError

    try:
        dest = ship(args.run_dir, args.dest, average=args.average, keep_value=args.keep_value,
                    laser_offset=args.laser_offset, v_gain=args.v_gain)
    except (ModelFormatError, ValueError, FileNotFoundError) as exc:
        print(f"drl-maca ship-model: error: {exc}", file=sys.stderr)
        return 2
    what = (f"mean policy of {1 + len(args.average)} models" if args.average
            else "policy + value network" if args.keep_value else "policy")
    if args.laser_offset is not None:
        what += f", laser {args.laser_offset:g} m ahead of the centre"
    if args.v_gain is not None:
        what += f", v_gain {args.v_gain:g}"
    print(f"wrote {dest} ({what} + normaliser, {sum(p.stat().st_size for p in dest.iterdir())} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
