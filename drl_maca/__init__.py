"""drl_maca: decentralized multi-robot collision avoidance with deep RL (Long et al., ICRA 2018).

Importing the package is cheap: numba, torch and rclpy are only imported by the submodules that
need them (``drl_maca.sim``, ``drl_maca.rl``, ``drl_maca.ros``).
"""

__version__ = "0.1.0"

__all__ = ["__version__", "parallel_env"]


def parallel_env(**kwargs):
    """PettingZoo ``ParallelEnv`` over the simulator (see ``drl_maca.sim.pettingzoo_env``).

    The simulator is imported on the first call, not at package import.
    """
    from drl_maca.sim.pettingzoo_env import parallel_env as _parallel_env

    return _parallel_env(**kwargs)
