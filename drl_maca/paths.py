"""Where the package's data (config/, models/) lives, in every way the package can be installed.

Resolution order of :func:`share_dir`:

1. **Source checkout** -- the ``drl_maca`` package is imported from a directory whose parent
   holds this project's ``package.xml`` and ``setup.py`` (a plain checkout, ``pip install -e``
   as done by ``make venv``, or ``colcon build --symlink-install``). Code imported from a
   checkout uses that checkout's data, even when some sourced workspace also has an (older)
   installed drl_maca in the ament index. (An editable pip install registers nothing in the
   ament index: setuptools does not install ``data_files`` in editable mode.)
2. **ament index** -- ``ament_index_python.get_package_share_directory("drl_maca")``, i.e.
   ``<prefix>/share/drl_maca`` of a ``colcon build`` install (or a pip install) found through
   ``AMENT_PREFIX_PATH``.
3. **Python prefix** -- ``<sys.prefix>/share/drl_maca`` (a non-editable ``pip install .`` used
   without ``AMENT_PREFIX_PATH``).

Everything returns :class:`pathlib.Path`; nothing here imports rclpy.
"""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "drl_maca"

__all__ = [
    "PACKAGE",
    "share_dir",
    "config_dir",
    "scenarios_dir",
    "models_dir",
    "default_model_dir",
    "source_root",
]


def source_root() -> Path | None:
    """The project root if the package is imported from a source checkout, else None."""
    root = Path(__file__).resolve().parent.parent
    manifest = root / "package.xml"
    if not (manifest.is_file() and (root / "setup.py").is_file()):
        return None
    try:
        text = manifest.read_text(encoding="utf-8")
    except OSError:
        return None
    return root if f"<name>{PACKAGE}</name>" in text else None


def _ament_share() -> Path | None:
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(PACKAGE))
    except (LookupError, OSError, ValueError):
        # PackageNotFoundError is a KeyError; an unset AMENT_PREFIX_PATH raises EnvironmentError.
        return None


def share_dir() -> Path:
    """The directory holding ``package.xml``, ``config/`` and ``models/`` (see module doc)."""
    src = source_root()
    if src is not None:
        return src
    ament = _ament_share()
    if ament is not None and ament.is_dir():
        return ament
    prefix = Path(sys.prefix) / "share" / PACKAGE
    if prefix.is_dir():
        return prefix
    raise FileNotFoundError(
        f"cannot find the {PACKAGE} share directory: not a source checkout, "
        f"'{PACKAGE}' is not in the ament index (AMENT_PREFIX_PATH), and {prefix} does not "
        "exist. Source the colcon workspace (source install/setup.bash) or run from the "
        "repository (make venv)."
    )


def config_dir() -> Path:
    """``<share>/config`` (parameter files, ``scenarios/*.yaml``)."""
    return share_dir() / "config"


def scenarios_dir() -> Path:
    """``<share>/config/scenarios`` (YAML scenario files)."""
    return config_dir() / "scenarios"


def models_dir() -> Path:
    """``<share>/models`` (trained policies, one directory each: model.json + *.safetensors)."""
    return share_dir() / "models"


def default_model_dir() -> Path:
    """``<share>/models/stage2``, the policy used when none is named (may not exist yet)."""
    return models_dir() / "stage2"
