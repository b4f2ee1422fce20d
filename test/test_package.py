"""Package skeleton: manifest, CLI dispatcher, paths, ROS environment and a real colcon build."""
import ast
import json
import os
import shutil
import socket
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
REQUIRED_EXEC_DEPENDS = {
    "rclpy",
    "sensor_msgs",
    "nav_msgs",
    "geometry_msgs",
    "std_msgs",
    "rosgraph_msgs",
    "visualization_msgs",
    "diagnostic_msgs",
    "builtin_interfaces",
    "rcl_interfaces",
    "python3-numpy",
}
#: exec_depends the code imports only where they are installed (not among the PyPI wheels).
OPTIONAL_EXEC_DEPENDS = {"tf2_msgs"}
MARKER = Path("share/ament_index/resource_index/packages/drl_maca")


def run(cmd, env=None, cwd=None, timeout=120):
    return subprocess.run(
        [str(c) for c in cmd], env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


def command_names():
    from drl_maca.cli import COMMANDS

    return list(COMMANDS)


# ---------------------------------------------------------------------------- package.xml


def test_package_xml_is_format3_ament_python_with_required_depends():
    tree = ET.parse(ROOT / "package.xml")
    pkg = tree.getroot()
    assert pkg.tag == "package" and pkg.get("format") == "3"
    assert pkg.findtext("name") == "drl_maca"
    assert pkg.findtext("license") == "Apache-2.0"
    assert pkg.findtext("maintainer") == "drl_maca team"
    assert pkg.find("maintainer").get("email")  # format 3 requires one
    assert pkg.findtext("export/build_type") == "ament_python"
    exec_depends = {e.text for e in pkg.findall("exec_depend")}
    missing = REQUIRED_EXEC_DEPENDS - exec_depends
    assert not missing, f"package.xml lacks exec_depend {sorted(missing)}"
    assert "python3-pytest" in {e.text for e in pkg.findall("test_depend")}


def test_every_imported_ros_message_package_is_an_exec_depend():
    """package.xml names every message package the code imports (``from X.msg import ...``)."""
    import re

    imported = set()
    for f in (ROOT / "drl_maca").rglob("*.py"):
        imported |= set(re.findall(r"^\s*from (\w+)\.msg import", f.read_text(encoding="utf-8"), re.M))
    assert {"sensor_msgs", "diagnostic_msgs"} <= imported  # the scan finds them at all
    exec_depends = {e.text for e in ET.parse(ROOT / "package.xml").getroot().findall("exec_depend")}
    assert not imported - exec_depends, f"package.xml lacks exec_depend {sorted(imported - exec_depends)}"
    # and the venv check below covers every one of them but the optional ones
    assert not imported - REQUIRED_EXEC_DEPENDS - OPTIONAL_EXEC_DEPENDS


def test_versions_agree():
    import drl_maca

    manifest = ET.parse(ROOT / "package.xml").getroot().findtext("version")
    assert drl_maca.__version__ == "0.1.0"
    assert manifest == drl_maca.__version__, "bump package.xml <version> with drl_maca.__version__"


def test_venv_provides_every_ros_exec_depend():
    """The venv's ROS wheels satisfy package.xml: each dependency is in its ament index."""
    index = Path(sys.prefix) / "share/ament_index/resource_index/packages"
    ros_deps = sorted(REQUIRED_EXEC_DEPENDS - {"python3-numpy"})
    missing = [d for d in ros_deps if not (index / d).is_file()]
    assert not missing, f"not in {index}: {missing}"


def test_console_scripts_point_to_existing_functions():
    """Each CONSOLE_SCRIPTS line of setup.py names an importable module with that function."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    scripts = None
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "CONSOLE_SCRIPTS" for t in node.targets
        ):
            scripts = ast.literal_eval(node.value)
    assert scripts, "setup.py must define CONSOLE_SCRIPTS = [...]"
    assert "drl-maca = drl_maca.cli:main" in scripts
    import importlib

    for line in scripts:
        name, _, target = (part.strip() for part in line.partition("="))
        module, _, func = target.partition(":")
        mod = importlib.import_module(module)
        assert callable(getattr(mod, func, None)), f"{name}: {module} has no {func}()"


# ---------------------------------------------------------------------------- import cost


def test_package_import_does_not_load_heavy_modules():
    code = (
        "import sys, drl_maca, drl_maca.cli, drl_maca.paths, drl_maca.bench;"
        "print(sorted(m for m in ('numba', 'torch', 'rclpy', 'matplotlib') if m in sys.modules))"
    )
    res = run([sys.executable, "-c", code], cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


# ---------------------------------------------------------------------------- CLI


def test_drl_maca_help_from_venv_lists_all_commands():
    exe = VENV_BIN / "drl-maca"
    assert exe.is_file() and os.access(exe, os.X_OK), f"{exe} missing: run make venv"
    res = run([exe, "--help"])
    assert res.returncode == 0, res.stderr
    for name in command_names():
        assert f"  {name} " in res.stdout, f"{name} missing from --help:\n{res.stdout}"
    assert set(command_names()) >= {
        "show", "bench", "train", "eval", "export-onnx", "demo", "fleet", "replay"
    }


def test_drl_maca_version_and_unknown_command():
    exe = VENV_BIN / "drl-maca"
    res = run([exe, "--version"])
    assert (res.returncode, res.stdout.strip()) == (0, "drl-maca 0.1.0")
    res = run([exe, "no-such-command", "--flag"])
    assert res.returncode == 2
    assert "unknown command 'no-such-command'" in res.stderr
    assert "Traceback" not in res.stderr
    res = run([exe])
    assert res.returncode == 2 and "usage: drl-maca" in res.stdout


def test_unavailable_command_is_reported_not_raised(capsys):
    from drl_maca.cli import run_command

    table = {"ghost": ("drl_maca._no_such_module_for_tests", "never there")}
    assert run_command("drl-maca", table, ["ghost", "x"]) == 2
    err = capsys.readouterr().err
    assert "command ghost is not available: No module named 'drl_maca._no_such_module_for_tests'" in err


def test_module_without_main_is_reported(capsys):
    from drl_maca.cli import run_command

    assert run_command("drl-maca", {"paths": ("drl_maca.paths", "no main")}, ["paths"]) == 2
    assert "has no main(argv) function" in capsys.readouterr().err


def test_dispatch_passes_remaining_args_to_bench(capsys):
    """drl-maca bench --help -> drl_maca.bench.main(['--help']) -> the bench table."""
    from drl_maca.cli import main

    assert main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: drl-maca bench")
    for name in ("sim", "train", "policy"):
        assert f"  {name} " in out
    assert main(["bench", "nope"]) == 2
    assert "drl-maca bench: unknown command 'nope'" in capsys.readouterr().err


def test_command_exit_status_from_argparse_is_returned():
    """A command's argparse error (SystemExit 2) becomes the return value, not an exception."""
    from drl_maca.cli import main

    assert main(["demo", "--robots", "not-a-number"]) == 2


# ---------------------------------------------------------------------------- machine_info


def test_machine_info_describes_machine_without_hostname():
    import numpy

    from drl_maca.bench import machine_info

    info = machine_info()
    assert info["cpu_count"] == os.cpu_count()
    assert info["numpy"] == numpy.__version__
    assert info["python"] == ".".join(map(str, sys.version_info[:3]))
    assert 1 <= info["cpus_usable"] <= info["cpu_count"]
    if info["physical_cores"] is not None:
        assert 1 <= info["physical_cores"] <= info["cpu_count"]
    if Path("/proc/cpuinfo").is_file():
        assert info["cpu_model"]
    text = json.dumps(info)  # must be JSON-serialisable
    host = socket.gethostname()
    if len(host) >= 6:
        assert host not in text


# ---------------------------------------------------------------------------- paths


def test_paths_in_source_checkout():
    from drl_maca import paths

    assert paths.source_root() == ROOT
    assert paths.share_dir() == ROOT
    assert paths.config_dir() == ROOT / "config"
    assert paths.scenarios_dir() == ROOT / "config" / "scenarios"
    assert paths.models_dir() == ROOT / "models"
    assert paths.default_model_dir() == ROOT / "models" / "stage2"


# ---------------------------------------------------------------------------- ROS environment


def test_rclpy_node_round_trip_in_test_environment():
    """rclpy imports, a node starts, and a message published on a topic reaches its subscriber."""
    import rclpy
    from ament_index_python.packages import get_package_share_directory
    from std_msgs.msg import String

    assert Path(get_package_share_directory("rclpy")).is_dir()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("drl_maca_test_package", context=ctx)
        got = []
        node.create_subscription(String, "drl_maca_test_topic", lambda m: got.append(m.data), 10)
        pub = node.create_publisher(String, "drl_maca_test_topic", 10)
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        for _ in range(100):  # up to ~10 s for discovery on a loaded machine
            pub.publish(String(data="hello"))
            executor.spin_once(timeout_sec=0.1)
            if got:
                break
        assert got and got[0] == "hello"
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


# ---------------------------------------------------------------------------- colcon build


def _copy_ignore(root: Path):
    top_level = {".venv", ".git", "build", "install", "log", "out", "runs", "checkpoints",
                 ".pytest_cache"}

    def ignore(directory, names):
        skip = {n for n in names if n == "__pycache__" or n.endswith((".pyc", ".egg-info", ".mcap"))}
        if Path(directory).resolve() == root:
            skip |= top_level & set(names)
        return skip

    return ignore


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    """``colcon build`` of a copy of this package in a temporary workspace -> install prefix."""
    ws = tmp_path_factory.mktemp("colcon_ws")
    shutil.copytree(ROOT, ws / "src" / "drl_maca", ignore=_copy_ignore(ROOT), symlinks=True)
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix, COLCON_HOME=str(ws / "colcon_home"))
    env.pop("COLCON_DEFAULTS_FILE", None)
    cmd = [
        VENV_BIN / "colcon", "--log-base", ws / "log", "build",
        "--base-paths", ws / "src",
        "--build-base", ws / "build",
        "--install-base", ws / "install",
        "--executor", "sequential",
        "--event-handlers", "console_direct+",
    ]
    res = run(cmd, env=env, cwd=ws, timeout=900)
    assert res.returncode == 0, f"colcon build failed:\n{res.stdout[-6000:]}\n{res.stderr[-6000:]}"
    return ws / "install"


def _installed_env(install: Path):
    prefix = install / "drl_maca"
    site = sorted(prefix.glob("lib/python3*/site-packages"))
    assert site, f"no site-packages under {prefix}/lib"
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{prefix}{os.pathsep}{sys.prefix}")
    env["PYTHONPATH"] = os.pathsep.join([str(site[0])] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    return prefix, env


@pytest.mark.slow
def test_colcon_build_installs_ament_marker_and_data(colcon_install):
    prefix = colcon_install / "drl_maca"
    assert (prefix / MARKER).is_file()
    share = prefix / "share" / "drl_maca"
    assert (share / "package.xml").read_text() == (ROOT / "package.xml").read_text()
    # every file of config/ and models/ is installed at the same relative place
    for top in ("config", "models"):
        for f in (ROOT / top).rglob("*"):
            if f.is_file() and "__pycache__" not in f.parts and not f.name.startswith("."):
                assert (share / f.relative_to(ROOT)).is_file(), f"{f.relative_to(ROOT)} not installed"


@pytest.mark.slow
def test_colcon_install_is_found_by_ament_index(colcon_install):
    prefix = colcon_install / "drl_maca"
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix))
    code = "from ament_index_python import get_package_prefix; print(get_package_prefix('drl_maca'))"
    res = run([sys.executable, "-c", code], env=env, cwd=colcon_install)
    assert res.returncode == 0, res.stderr
    assert Path(res.stdout.strip()) == prefix


@pytest.mark.slow
def test_colcon_installed_executable_runs(colcon_install):
    prefix, env = _installed_env(colcon_install)
    exe = prefix / "lib" / "drl_maca" / "drl-maca"  # where `ros2 run drl_maca drl-maca` looks
    assert exe.is_file() and os.access(exe, os.X_OK)
    res = run([exe, "--help"], env=env, cwd=colcon_install)
    assert res.returncode == 0, res.stderr
    for name in command_names():
        assert f"  {name} " in res.stdout


@pytest.mark.slow
def test_colcon_installed_package_uses_installed_share(colcon_install):
    """The installed copy (not the checkout) is imported and finds its data via the ament index."""
    prefix, env = _installed_env(colcon_install)
    code = (
        "import drl_maca, drl_maca.paths as p;"
        "print(drl_maca.__file__); print(p.share_dir()); print(p.default_model_dir())"
    )
    res = run([sys.executable, "-c", code], env=env, cwd=colcon_install)
    assert res.returncode == 0, res.stderr
    module_file, share, model = (Path(line) for line in res.stdout.split())
    assert prefix in module_file.parents
    assert share == prefix / "share" / "drl_maca"
    assert model == share / "models" / "stage2"


@pytest.mark.slow
def test_colcon_setup_bash_exposes_package(colcon_install):
    """`source install/setup.bash` (what ROS users do) makes the package importable and indexed."""
    script = (
        f"source {colcon_install}/setup.bash && "
        "python -c 'import drl_maca, ament_index_python as a; "
        "print(drl_maca.__file__); print(a.get_package_prefix(\"drl_maca\"))'"
    )
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix, PATH=f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}")
    res = run(["bash", "-c", script], env=env, cwd=colcon_install)
    assert res.returncode == 0, res.stderr
    module_file, prefix = (Path(line) for line in res.stdout.split())
    assert colcon_install / "drl_maca" in module_file.parents
    assert prefix == colcon_install / "drl_maca"


# ---------------------------------------------------------------------------- demo


def test_goal_controller_hand_computed():
    import numpy as np

    from drl_maca.demo import goal_controller
    from drl_maca.sim import Observation

    goal = np.array([[0.5, 0.3], [3.0, -2.0], [0.0, 0.0]], np.float32)
    obs = Observation(np.zeros((3, 3, 512), np.float32), goal, np.zeros((3, 2), np.float32))
    np.testing.assert_allclose(goal_controller(obs), [[0.5, 0.6], [1.0, -1.0], [0.0, 0.0]], atol=1e-6)


def _outcome_counts(text):
    counts = {}
    for name in ("arrived", "robot collision", "obstacle collision", "timeout", "not ended"):
        for line in text.splitlines():
            if line.strip().startswith(name) and line.split()[-1].isdigit():
                counts[name] = int(line.split()[-1])
    return counts


def test_demo_with_goal_controller_reports_every_robot(tmp_path, capsys):
    from drl_maca.demo import main

    png = tmp_path / "traj.png"
    assert main(["--robots", "4", "--policy", "goal", "--out", str(png)]) == 0
    out = capsys.readouterr().out
    counts = _outcome_counts(out)
    assert sum(counts.values()) == 4, out
    assert "success rate" in out and "go-to-goal" in out
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_learned_policy_from_model_dir(tmp_path, capsys):
    from drl_maca.demo import main
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    model = tmp_path / "model"
    save_model(model, PolicyNet(seed=0), None, ObsNormalizer(), meta={})
    assert main(["--robots", "3", "--policy", "learned", "--model", str(model), "--no-plot"]) == 0
    out = capsys.readouterr().out
    assert f"policy: learned policy {model} (deterministic)" in out
    assert sum(_outcome_counts(out).values()) == 3
    # a model of 4 stacked scans (PPOConfig.frames): the demo's simulator stacks 4
    wide = tmp_path / "wide"
    save_model(wide, PolicyNet(512, 4, seed=0), None, ObsNormalizer(512, 4), meta={})
    assert main(["--robots", "3", "--policy", "learned", "--model", str(wide), "--no-plot"]) == 0
    assert sum(_outcome_counts(capsys.readouterr().out).values()) == 3


def test_demo_learned_policy_missing_model_is_an_error(tmp_path, capsys):
    from drl_maca.demo import main

    assert main(["--policy", "learned", "--model", str(tmp_path / "none"), "--no-plot"]) == 1
    assert "cannot use the learned policy: no trained model in" in capsys.readouterr().err

def test_demo_without_shipped_model_runs_nh_orca(tmp_path, capsys):
    from drl_maca.demo import main

    # an empty directory stands in for a missing shipped model
    assert main(["--robots", "4", "--model", str(tmp_path / "none"), "--no-plot"]) == 0
    out = capsys.readouterr().out
    assert "no shipped model" in out and "policy: NH-ORCA baseline" in out
    counts = _outcome_counts(out)
    assert sum(counts.values()) == 4
    assert counts.get("arrived", 0) == 4, out  # NH-ORCA solves the 4-robot circle
