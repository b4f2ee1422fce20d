"""The PettingZoo view passes the official API test and agrees with the batched core."""
import numpy as np
from pettingzoo.test import parallel_api_test

import drl_maca


def test_parallel_api_test_default_env():
    env = drl_maca.parallel_env()  # callable with no arguments
    assert len(env.possible_agents) == 4
    parallel_api_test(env, num_cycles=200)


def test_parallel_api_test_with_noncooperative_agents():
    env = drl_maca.parallel_env(scenario="noncooperative", num_robots=None, seed=3)
    # the 2 non-cooperative agents are not PettingZoo agents
    assert len(env.possible_agents) == env.sim.num_robots - 2
    parallel_api_test(env, num_cycles=100)


def test_observations_and_agent_removal_follow_the_core():
    env = drl_maca.parallel_env(scenario="circle", num_robots=4, seed=0)
    obs, _ = env.reset(seed=0)
    assert obs["robot_0"]["scans"].shape == (3, 512)
    assert env.observation_space("robot_0").contains(obs["robot_0"])
    steps = 0
    while env.agents and steps < 400:
        acts = {}
        for a in env.agents:
            d, ang = obs[a]["goal"]
            acts[a] = np.array([min(1.0, d) * (abs(ang) < 0.5), np.clip(2 * ang, -1, 1)], np.float32)
        obs, rew, term, trunc, info = env.step(acts)
        steps += 1
        for a in term:
            if term[a] or trunc[a]:
                assert a not in env.agents
    assert not env.agents  # every robot ended (arrived, collided or timed out)
    assert set(env.sim.outcome[env.sim.controlled].tolist()) <= {1, 2, 3, 4}
