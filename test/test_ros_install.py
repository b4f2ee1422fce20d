"""`ros2 run drl_maca policy_node|sim_node|trainer_node` works from a colcon install: the executables are in
<prefix>/lib/drl_maca/ of the prefix that ament_index_python finds, and they run."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from test_ros_support import ROOT, ros_env

SKIP = {".venv", ".git", "build", "install", "log", "out", "runs", "checkpoints", ".pytest_cache"}


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ros_ws")

    def ignore(directory, names):
        skip = {n for n in names if n == "__pycache__" or n.endswith((".pyc", ".egg-info", ".mcap"))}
        return skip | (SKIP & set(names) if Path(directory).resolve() == ROOT else set())

    shutil.copytree(ROOT, ws / "src" / "drl_maca", ignore=ignore, symlinks=True)
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix, COLCON_HOME=str(ws / "colcon_home"))
    env.pop("COLCON_DEFAULTS_FILE", None)
    res = subprocess.run(
        ["timeout", "-k", "5", "300", str(Path(sys.executable).parent / "colcon"), "--log-base", str(ws / "log"),
         "build", "--base-paths", str(ws / "src"), "--build-base", str(ws / "build"),
         "--install-base", str(ws / "install"), "--executor", "sequential"],
        env=env, cwd=ws, capture_output=True, text=True, timeout=320)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return ws / "install" / "drl_maca"


def test_ros2_run_lookup_finds_both_executables(install):
    code = ("import os; from ament_index_python.packages import get_package_prefix as g; p = g('drl_maca');"
            "print(p); [print(os.access(os.path.join(p, 'lib', 'drl_maca', e), os.X_OK)) "
            "for e in ('policy_node', 'sim_node', 'trainer_node')]")
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{install}{os.pathsep}{sys.prefix}")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == [str(install), "True", "True", "True"]
    assert (install / "share" / "drl_maca" / "launch" / "fleet.launch.py").is_file()


@pytest.mark.parametrize("exe,param", [("policy_node", "controller:=bogus"), ("sim_node", "mode:=bogus"),
                                       ("trainer_node", "executor:=bogus")])
def test_installed_executables_start_and_validate_parameters(install, exe, param):
    site = sorted(install.glob("lib/python3*/site-packages"))
    env = ros_env(AMENT_PREFIX_PATH=f"{install}{os.pathsep}{sys.prefix}", PYTHONPATH=str(site[0]))
    res = subprocess.run(["timeout", "-k", "5", "60", str(install / "lib" / "drl_maca" / exe), "--ros-args",
                          "-p", param], env=env, capture_output=True, text=True, timeout=90)
    assert res.returncode == 2, res.stdout + res.stderr
    assert f"{exe}: invalid configuration" in res.stderr and "bogus" in res.stderr
