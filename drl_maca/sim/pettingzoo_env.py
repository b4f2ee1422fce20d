"""A PettingZoo ``ParallelEnv`` view over the batched simulator.

The batched array API (:class:`drl_maca.sim.MultiRobotSim`) stays the primary one; this view is
for tools that speak PettingZoo. Agents are ``robot_<i>`` for the policy-driven robots (the
non-cooperative ones drive themselves). An agent leaves ``env.agents`` once it terminates
(arrival, collision) or is truncated (time limit); the world runs in evaluation mode, so ended
robots stay where they stopped.

Observations are dicts ``{"scans": (3, 512), "goal": (2,), "vel": (2,)}`` (float32); actions
are ``(v, w)`` boxes ``[0, v_max] x [-w_max, w_max]``.
"""
from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .config import SimConfig
from .world import OUTCOME_NAMES, MultiRobotSim


class DrlMacaParallelEnv(ParallelEnv):
    """PettingZoo parallel environment of one scenario.

    Args:
        scenario: a registry name (``drl_maca.sim.scenarios``), a YAML scenario file, a
            :class:`Scenario`, or a generator ``rng -> Scenario``.
        num_robots: robots for scenarios that take a count (e.g. ``circle``).
        seed: seed used by the first ``reset()`` without a seed.
        config: simulator constants.
    """

    metadata = {"name": "drl_maca_v0", "render_modes": []}

    def __init__(self, scenario="circle", num_robots: int | None = 4, seed: int | None = None,
                 config: SimConfig | None = None):
        source = scenario
        if isinstance(scenario, str):
            from .scenario_io import resolve_scenario

            source = resolve_scenario(scenario, num_robots=num_robots)
        self._seed = 0 if seed is None else int(seed)
        self.sim = MultiRobotSim([source], seed=self._seed, mode="eval", config=config)
        cfg = self.sim.config
        self._ids = np.flatnonzero(self.sim.controlled)
        self.possible_agents = [f"robot_{i}" for i in self._ids]
        self.agents = []
        self._index = {a: int(i) for a, i in zip(self.possible_agents, self._ids)}
        self._obs_space = spaces.Dict({
            "scans": spaces.Box(0.0, cfg.range_max, (cfg.frames, cfg.num_beams), dtype=np.float32),
            "goal": spaces.Box(np.array([0.0, -np.pi], np.float32), np.array([np.inf, np.pi], np.float32), dtype=np.float32),
            "vel": spaces.Box(np.array([0.0, -cfg.w_max], np.float32), np.array([cfg.v_max, cfg.w_max], np.float32), dtype=np.float32),
        })
        self._act_space = spaces.Box(np.array([0.0, -cfg.w_max], np.float32),
                                     np.array([cfg.v_max, cfg.w_max], np.float32), dtype=np.float32)
        self._obs = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    def _agent_obs(self, obs, agents):
        return {a: {"scans": obs.scans[self._index[a]], "goal": obs.goal[self._index[a]],
                    "vel": obs.vel[self._index[a]]} for a in agents}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._seed = int(seed)
        obs = self.sim.reset(seed=self._seed)
        self._seed += 1  # the next reset without a seed draws a new episode
        self._obs = obs
        self.agents = list(self.possible_agents)
        return self._agent_obs(obs, self.agents), {a: {} for a in self.agents}

    def step(self, actions):
        n = self.sim.num_robots
        batch = np.zeros((n, 2))
        for a, act in actions.items():
            if a not in self._index:
                raise KeyError(f"unknown agent {a!r}; agents are {self.possible_agents[:4]}...")
            batch[self._index[a]] = np.asarray(act, dtype=np.float64).reshape(2)
        for a in self.agents:
            if a not in actions:  # an agent without an action stands still this step
                batch[self._index[a]] = 0.0
        obs, reward, term, trunc, info = self.sim.step(batch)
        self._obs = obs
        live = self.agents
        observations = self._agent_obs(obs, live)
        rewards = {a: float(reward[self._index[a]]) for a in live}
        terminations = {a: bool(term[self._index[a]]) for a in live}
        truncations = {a: bool(trunc[self._index[a]]) for a in live}
        infos = {a: {"outcome": OUTCOME_NAMES[int(info["outcome"][self._index[a]])],
                     **{k: float(v[self._index[a]]) for k, v in info["reward_terms"].items()}} for a in live}
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def state(self):
        st = self.sim.state
        return np.concatenate([st.pos.ravel(), st.theta, st.vel_cmd.ravel(), st.goal.ravel()]).astype(np.float32)

    def render(self):
        return None

    def close(self):
        pass


def parallel_env(scenario="circle", num_robots: int | None = 4, seed: int | None = None,
                 config: SimConfig | None = None) -> DrlMacaParallelEnv:
    """``drl_maca.parallel_env()``: a PettingZoo ParallelEnv (defaults: 4-robot circle)."""
    return DrlMacaParallelEnv(scenario=scenario, num_robots=num_robots, seed=seed, config=config)
