"""``drl-maca bench``: benchmark dispatcher and the machine description every benchmark reports.

Sub-commands (each a module with ``main(argv) -> int`` that prints its results, JSON with
``--json``):

- ``sim``    -> ``drl_maca.bench.sim``    simulator step throughput
- ``train``  -> ``drl_maca.bench.train``  PPO update / rollout throughput
- ``policy`` -> ``drl_maca.bench.policy`` policy inference latency
- ``reproject`` -> ``drl_maca.bench.reproject`` scan resampling / re-projection per scan
- ``ros``    -> ``drl_maca.ros.bench``    scan -> cmd_vel latency of a policy_node over DDS
- ``ros-train`` -> ``drl_maca.ros.bench_train`` training throughput over ROS topics (1 and 2
  sim_nodes) next to the in-process trainer

Every benchmark's JSON carries ``"machine": machine_info()`` so numbers can be compared only
between runs on the same kind of machine.
"""
from __future__ import annotations

import os
import platform
import sys
from typing import Optional, Sequence

#: sub-command -> (module with ``main(argv)``, one-line help)
BENCHMARKS = {
    "sim": ("drl_maca.bench.sim", "simulator steps per second (e.g. --robots 58 --json)"),
    "train": ("drl_maca.bench.train", "PPO rollout and update throughput"),
    "policy": ("drl_maca.bench.policy", "policy inference latency and throughput"),
    "reproject": ("drl_maca.bench.reproject", "scan resampling and re-projection to the model's laser, per scan"),
    "ros": ("drl_maca.ros.bench", "scan -> cmd_vel latency of one policy_node over DDS"),
    "ros-train": ("drl_maca.ros.bench_train",
                  "training robot-steps/s over ROS topics (1, 2 sim_nodes) vs in-process"),
}


def _read(path: str) -> str:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except OSError:
        return ""


def cpu_has_native_bf16(cpuinfo: str = "/proc/cpuinfo") -> Optional[bool]:
    """Whether the CPU computes bfloat16 matrix products in hardware: True if its flags name
    ``amx_bf16`` or ``avx512_bf16``, False if they name neither (bf16 autocast is then emulated:
    11-13x slower than fp32 on a 2-core AMD EPYC with AVX2, ``drl-maca bench train``), None where
    ``cpuinfo`` cannot be read or has no flags (not Linux)."""
    flags = next((line.split(":", 1)[1].split() for line in _read(str(cpuinfo)).splitlines()
                  if line.startswith("flags") and ":" in line), None)
    return None if flags is None else bool({"amx_bf16", "avx512_bf16"} & set(flags))


def _cpu_model_and_cores() -> tuple:
    """(model name, physical core count or None) from /proc/cpuinfo (Linux)."""
    model = None
    cores = set()
    phys = core = None
    for line in _read("/proc/cpuinfo").splitlines():
        key, _, value = line.partition(":")
        key, value = key.strip(), value.strip()
        if key == "model name" and model is None:
            model = value
        elif key == "physical id":
            phys = value
        elif key == "core id":
            core = value
        elif not key:  # blank line ends a processor block
            if core is not None:
                cores.add((phys, core))
            phys = core = None
    if core is not None:
        cores.add((phys, core))
    return model or platform.processor() or None, (len(cores) or None)


def _dist_version(name: str) -> Optional[str]:
    """Installed version of a distribution, without importing it (torch takes seconds)."""
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _mem_total_gib() -> Optional[float]:
    for line in _read("/proc/meminfo").splitlines():
        if line.startswith("MemTotal:"):
            try:
                return round(int(line.split()[1]) / (1024 * 1024), 1)
            except (IndexError, ValueError):
                return None
    return None


def machine_info() -> dict:
    """Description of this machine and software stack for benchmark JSON (no host name)."""
    model, cores = _cpu_model_and_cores()
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    return {
        "cpu_model": model,
        "physical_cores": cores,
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "mem_total_gib": _mem_total_gib(),
        "os": f"{platform.system()} {platform.release()}",
        "arch": platform.machine(),
        "python": platform.python_version(),
        "numpy": _dist_version("numpy"),
        "numba": _dist_version("numba"),
        "torch": _dist_version("torch"),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "numba_num_threads": os.environ.get("NUMBA_NUM_THREADS"),
    }


def describe_machine(info: Optional[dict]) -> str:
    """One line for a :func:`machine_info` dict (CPU, cores, OS, Python, numpy, numba, torch);
    "not recorded" for None or an empty dict (a result from before machines were recorded)."""
    if not info:
        return "not recorded"
    return (f"{info.get('cpu_model')} ({info.get('physical_cores')} cores, {info.get('cpus_usable')} usable), "
            f"{info.get('os')}, Python {info.get('python')}, numpy {info.get('numpy')}, "
            f"numba {info.get('numba')}, torch {info.get('torch')}")


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``drl-maca bench <benchmark> [args...]``."""
    from drl_maca.cli import run_command

    if argv is None:
        argv = sys.argv[1:]
    return run_command(
        "drl-maca bench",
        BENCHMARKS,
        argv,
        description="Benchmarks; each prints JSON with --json, including a 'machine' block.",
    )
