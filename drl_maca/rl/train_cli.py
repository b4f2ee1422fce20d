"""``drl-maca train``: multi-scenario multi-stage PPO training (paper Sec. IV-C).

Examples::

    drl-maca train --stage 1 --out runs/stage1                       # Table I, paper mode
    drl-maca train --stage 1 --out runs/s1 --config fast             # config/ppo_fast.yaml
    drl-maca train --stage 2 --init runs/s1/model --out runs/stage2
    drl-maca train --stage 1 --out runs/stage1 --resume              # after a crash / kill -9
    drl-maca train --stage 1 --out runs/x --set t_max=4000 --set bf16=true --iterations 50

Config layers, later ones win: Table I defaults (or, with ``--resume`` and an existing
checkpoint, the checkpointed run's config), ``--config FILE`` (a path, or a name ``stage1`` /
``stage2`` / ``fast`` for ``config/ppo_<name>.yaml``), ``--set key=value`` (any
field of :class:`drl_maca.rl.config.PPOConfig`), ``--seed``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence


def resolve_config_path(name: str) -> Path:
    """A YAML path, or a short name of a shipped file (``fast`` -> config/ppo_fast.yaml)."""
    p = Path(name)
    if p.suffix in (".yaml", ".yml") or p.exists() or "/" in name:
        return p
    from drl_maca.paths import config_dir

    return config_dir() / f"ppo_{name}.yaml"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="drl-maca train",
        description="Train the shared collision-avoidance policy with multi-robot PPO "
                    "(Long et al., ICRA 2018, Algorithm 1).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Outputs in --out: checkpoint.pt (every iteration), model/ (every "
               "checkpoint_every iterations and at the end), progress.csv, tb/ (TensorBoard).")
    ap.add_argument("--stage", type=int, choices=(1, 2), required=True,
                    help="curriculum stage: 1 = 20 robots, random open scenario; "
                         "2 = 58 robots in the 7 training scenarios (lr_theta 2e-5)")
    ap.add_argument("--out", required=True, help="run directory")
    ap.add_argument("--init", metavar="MODEL_DIR",
                    help="start from this model's weights and normaliser (stage 2: the "
                         "stage-1 model, e.g. runs/stage1/model)")
    ap.add_argument("--init-value", metavar="MODEL_DIR",
                    help="with --init: take the value network from this model instead (e.g. a "
                         "run's critic for a shipped model, which has none)")
    ap.add_argument("--iterations", type=int, default=None,
                    help="total iterations of the run, resumed ones included "
                         "(default: 200 for stage 1, 400 for stage 2)")
    ap.add_argument("--seed", type=int, default=None, help="seed of everything (default 0)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the run checkpointed in --out (starts a new run if none)")
    ap.add_argument("--config", metavar="FILE.yaml",
                    help="YAML file of PPOConfig fields, or a shipped one by name: stage1 | "
                         "stage2 (Table I, paper mode) | fast (config/ppo_fast.yaml)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override one config field (repeatable), e.g. --set t_max=4000")
    ap.add_argument("--snapshot-every", type=int, default=0, metavar="N",
                    help="also keep the model of every N-th iteration in OUT/snapshots/itNNNNNN "
                         "(candidates for a checkpoint choice on validation seeds; default 0 = "
                         "off)")
    ap.add_argument("--no-tensorboard", action="store_true", help="do not write DIR/tb")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    return ap


def config_from_args(args: argparse.Namespace, base=None):
    """The run's :class:`~drl_maca.rl.config.PPOConfig` from parsed arguments: ``base`` (with
    ``--resume``, the checkpointed run's config; else Table I for ``--stage``), then
    ``--config``, ``--set`` and ``--seed``, later ones winning."""
    from drl_maca.rl.config import PPOConfig

    cfg = base if base is not None else PPOConfig.for_stage(args.stage)
    if args.config:
        cfg = cfg.with_yaml(str(resolve_config_path(args.config)))
    cfg = cfg.with_overrides(args.overrides)
    if args.seed is not None:
        cfg = cfg.replace(seed=args.seed)
    return cfg


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    from drl_maca.rl.checkpoint import CheckpointError
    from drl_maca.rl.config import ConfigError
    from drl_maca.rl.trainer import DEFAULT_ITERATIONS, Trainer

    prog = "drl-maca train"
    try:
        cfg = config_from_args(args, Trainer.saved_config(args.out) if args.resume else None)
        iterations = (args.iterations if args.iterations is not None
                      else DEFAULT_ITERATIONS[args.stage])
        if iterations < 0:
            raise ConfigError(f"--iterations must be >= 0, got {iterations}")
        trainer = Trainer(cfg, args.stage, args.out, init_model=args.init, resume=args.resume,
                          init_value=args.init_value,
                          tensorboard=not args.no_tensorboard,
                          stream=None if args.quiet else sys.stdout,
                          snapshot_every=args.snapshot_every)
    except (ConfigError, CheckpointError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # model format / dimension mismatches of --init
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    # SIGTERM (kill, systemd, docker stop) ends the run at the next iteration boundary with the
    # model saved; SIGINT (Ctrl-C) stops at once and saves the model of the last iteration.
    import signal
    import threading

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda *_: trainer.request_stop())
    try:
        trainer.train(iterations)
    except KeyboardInterrupt:
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    if trainer.stop_requested:
        return 143
    if not args.quiet:
        print(f"{prog}: done, {trainer.iteration} iterations, {trainer.robot_steps} robot-steps, "
              f"{trainer.wall_time_s:.0f} s; model in {Path(args.out) / 'model'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
