"""Build script of the drl_maca ROS 2 (ament_python) package.

The same file serves ``pip install [-e] .`` (used by ``make venv``) and ``colcon build``.
Run-time dependencies are declared in package.xml (ROS) and pinned in requirements.txt (pip);
they are deliberately not repeated as ``install_requires`` here.

To add an executable (for ``ros2 run drl_maca NAME`` and the venv's bin/), add ONE line to
CONSOLE_SCRIPTS below, once the module and its ``main()`` exist.
"""
import os
import re
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "drl_maca"
HERE = os.path.dirname(os.path.abspath(__file__))

#: Executables: "name = module:function". ``setup.cfg`` installs them into lib/drl_maca/ in
#: ROS installs (where ``ros2 run`` looks); pip puts them into the venv's bin/.
CONSOLE_SCRIPTS = [
    "drl-maca = drl_maca.cli:main",
    "policy_node = drl_maca.ros.policy_node:main",
    "sim_node = drl_maca.ros.sim_node:main",
    "trainer_node = drl_maca.ros.trainer_node:main",
]


def read_version() -> str:
    """The version from drl_maca/__init__.py (single source; package.xml must match)."""
    with open(os.path.join(HERE, PACKAGE, "__init__.py"), encoding="utf-8") as f:
        match = re.search(r'^__version__\s*=\s*"([^"]+)"', f.read(), re.MULTILINE)
    if not match:
        raise RuntimeError("drl_maca/__init__.py must define __version__ = \"X.Y.Z\"")
    return match.group(1)


def tree_data_files(top: str):
    """(install_dir, [files]) pairs for every file below ``top``, keeping the layout.

    ``top`` is relative to the package root (e.g. ``config``); files land in
    ``share/drl_maca/<top>/...``. Hidden files and __pycache__ are skipped.
    """
    entries = []
    root_dir = os.path.join(HERE, top)
    for dirpath, dirnames, filenames in os.walk(root_dir):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != "__pycache__")
        files = sorted(
            os.path.relpath(os.path.join(dirpath, f), HERE)
            for f in filenames
            if not f.startswith(".") and not f.endswith(".pyc")
        )
        if files:
            rel = os.path.relpath(dirpath, HERE)
            entries.append((os.path.join("share", PACKAGE, rel), files))
    return entries


data_files = [
    # Marker that makes ament_index (and so `ros2 run`, launch, get_package_share_directory)
    # find the package.
    ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
    ("share/" + PACKAGE, ["package.xml"]),
]
data_files += tree_data_files("config")
data_files += tree_data_files("models")
launch_files = sorted(glob("launch/*.py"))
if launch_files:
    data_files.append(("share/" + PACKAGE + "/launch", launch_files))

setup(
    name=PACKAGE,
    version=read_version(),
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=data_files,
    zip_safe=False,
    maintainer="drl_maca team",
    maintainer_email="drl_maca@example.com",
    description="Decentralized multi-robot collision avoidance with deep RL (Long et al., ICRA 2018)",
    license="Apache-2.0",
    python_requires=">=3.11",
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
