"""``drl-maca``: one entry point that dispatches to the package's command modules.

Each command is a module with ``main(argv: list[str]) -> int`` that builds its own argparse
parser (``prog="drl-maca <command>"``). Modules are imported only when their command runs, so
``drl-maca --help`` stays fast and works while parts of the package are missing.

To add a command, add one row to :data:`COMMANDS`.
"""
from __future__ import annotations

import importlib
import sys
import traceback
from typing import Mapping, Optional, Sequence, Tuple

#: command -> (module with ``main(argv)``, one-line help). Order is the help order.
COMMANDS: Mapping[str, Tuple[str, str]] = {
    "demo": ("drl_maca.demo", "run a simulated circle crossing with the best available policy"),
    "show": ("drl_maca.sim.render", "draw a scenario or a run of the simulator"),
    "train": ("drl_maca.rl.train_cli", "train a policy with multi-scenario multi-stage PPO"),
    "eval": ("drl_maca.eval.cli", "evaluate policies on the paper's scenarios"),
    "demos": ("drl_maca.eval.demos", "record a controller's demonstrations (observation, action) to imitate"),
    "conflicts": ("drl_maca.eval.conflicts", "mine a conflict bank (layouts cut before a model's collisions) to train on"),
    "distill": ("drl_maca.rl.distill", "fold the safety shield's corrections into a model's network by regression"),
    "results": ("drl_maca.eval.results", "all evaluation suites, model vs NH-ORCA, one Markdown page"),
    "bench": ("drl_maca.bench", "benchmarks (sim, train, policy), JSON output"),
    "export-onnx": ("drl_maca.rl.export", "export a trained policy to ONNX"),
    "ship-model": ("drl_maca.rl.ship", "deployable copy (policy + normaliser + curve) of a run's model"),
    "fleet": ("drl_maca.ros.fleet", "run the simulator and one policy node per robot in ROS 2"),
    "replay": ("drl_maca.replay", "replay a recorded run"),
}

#: exit status for usage errors and commands that cannot run (as argparse uses).
EXIT_USAGE = 2


def _version() -> str:
    from drl_maca import __version__

    return __version__


def format_help(prog: str, commands: Mapping[str, Tuple[str, str]], description: str = "") -> str:
    """Usage text listing ``commands`` with their one-line help."""
    width = max(len(name) for name in commands)
    lines = [f"usage: {prog} [-h] [--version] <command> [args...]", ""]
    if description:
        lines += [description, ""]
    lines.append("commands:")
    lines += [f"  {name.ljust(width)}  {help_}" for name, (_, help_) in commands.items()]
    lines += ["", f"Run '{prog} <command> --help' for the options of a command."]
    return "\n".join(lines)


def run_command(
    prog: str,
    commands: Mapping[str, Tuple[str, str]],
    argv: Sequence[str],
    description: str = "",
) -> int:
    """Dispatch ``argv[0]`` through ``commands`` to ``module.main(argv[1:])``; return its status.

    Usage errors and commands whose module cannot be imported print a one-line message to
    stderr and return 2. Errors raised *by* a command propagate (with their traceback).
    """
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(format_help(prog, commands, description))
        return 0 if argv else EXIT_USAGE
    if argv[0] == "--version":
        print(f"{prog} {_version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in commands:
        kind = "option" if name.startswith("-") else "command"
        print(
            f"{prog}: unknown {kind} {name!r}; choose one of: {', '.join(commands)} "
            f"(see '{prog} --help')",
            file=sys.stderr,
        )
        return EXIT_USAGE
    module_name = commands[name][0]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:  # module (or one of its dependencies) not there (yet)
        print(f"{prog}: command {name} is not available: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # a module that fails while importing: show where, then say so
        traceback.print_exc()
        print(
            f"{prog}: command {name} is not available: importing {module_name} failed with "
            f"{type(exc).__name__}: {exc}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    entry = getattr(module, "main", None)
    if not callable(entry):
        print(
            f"{prog}: command {name} is not available: {module_name} has no main(argv) function",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        status = entry(rest)
    except SystemExit as exc:  # argparse's --help / usage errors inside the command
        code = exc.code
        if code is None:
            return 0
        if isinstance(code, int):
            return code
        print(code, file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog} {name}: interrupted", file=sys.stderr)
        return 130
    if status is None:
        return 0
    return int(status)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``drl-maca`` executable."""
    if argv is None:
        argv = sys.argv[1:]
    return run_command(
        "drl-maca",
        COMMANDS,
        argv,
        description="Decentralized multi-robot collision avoidance with deep RL "
        "(Long et al., ICRA 2018).",
    )


if __name__ == "__main__":
    sys.exit(main())
