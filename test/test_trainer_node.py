"""Training over ROS topics: sim_node (sim_mode train, lockstep) processes feeding the topic
collector / trainer_node over real Fast DDS.

* the observations, rewards, flags and bootstrap observations collected over topics are the
  in-process simulator's (replayed with the same seed and actions);
* two simulators feed one collector, one is SIGKILLed mid-rollout: it is dropped, its cut
  episodes are bootstrapped, the batch stays valid for GAE and the PPO update, and collection
  goes on with the other;
* trainer_node SIGKILLed mid-run and restarted with resume:=true continues from its checkpoint;
* a small learning run through topics: deterministic success rises from ~0 to >= 0.8.
"""
import csv
import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from test_ros_support import DOMAIN_ID, NodeProcess, ros_env

#: Two robots facing each other 1.0 m apart and a third one 2 m from its goal, 1.5 s time
#: limit: collisions, time-outs and group resets within a few steps.
DUEL_YAML = """name: duel
time_limit: 1.5
defaults: {radius: 0.12}
robots:
- {start: [-0.5, 0.0, 0.0], goal: [1.4, 0.3]}
- {start: [0.5, 0.0, 3.141593], goal: [-1.4, -0.3]}
- {start: [3.0, 3.0, 0.0], goal: [5.0, 3.0]}
"""
OPEN = ["-p", "scenario:=random_open", "-p", "num_robots:=1",
        "-p", "scenario_args:=side=5.0 min_trip=1.5 max_trip=3.0"]


def sim_args(ns, extra, seed=0, groups=1):
    return ["-r", f"__ns:={ns}", "-p", "mode:=lockstep", "-p", "sim_mode:=train",
            "-p", f"seed:={seed}", "-p", f"groups:={groups}", "-p", "marker_rate_hz:=0.0",
            "-p", "publish_tf:=false", *extra]


class Graph:
    """The test's rclpy context, node and events executor (this run's DDS domain)."""

    def __init__(self, name="trainer_test"):
        import rclpy

        from drl_maca.ros import make_executor

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN_ID)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = make_executor("single", context=self.ctx)
        self.executor.add_node(self.node)

    def spin_until(self, cond, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            self.executor.spin_once(timeout_sec=0.02)
        return cond()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def make_collector(graph, namespaces, seed=0, sim_timeout=10.0):
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer
    from drl_maca.ros.topic_rollout import SimLink, TopicCollector

    links = [SimLink(graph.node, ns) for ns in namespaces]
    assert graph.spin_until(lambda: all(lk.info is not None for lk in links), 90), \
        [lk.name for lk in links if lk.info is None]
    policy = PolicyNet(seed=seed)
    col = TopicCollector(graph.node, graph.executor, links, policy, ObsNormalizer(),
                         np.random.default_rng(seed), backend="torch", threads=1,
                         sim_timeout=sim_timeout, sync_window=3.0)
    actions = []
    sample = col._sample

    def recording_sample(mean):  # keep the exact float64 actions sent (for the replay)
        a, logp = sample(mean)
        actions.append(a.copy())
        return a, logp

    col._sample = recording_sample
    return col, actions


# ---------------------------------------------------------------------------- identity
def test_topic_rollout_is_the_in_process_rollout(tmp_path):
    """Replay the actions sent over topics in an in-process MultiRobotSim (same scenario, groups
    and seed): every observation, reward, flag and bootstrap observation must agree."""
    from drl_maca.rl.config import PPOConfig
    from drl_maca.rl.network import ValueNet
    from drl_maca.sim import MultiRobotSim
    from drl_maca.sim.scenario_io import resolve_scenario

    scen = tmp_path / "duel.yaml"
    scen.write_text(DUEL_YAML)
    sim = NodeProcess("drl_maca.ros.sim_node",
                      sim_args("/id", ["-p", f"scenario:={scen}"], seed=5, groups=3),
                      tmp_path / "sim.log")
    graph = Graph()
    try:
        col, sent = make_collector(graph, ["/id"])
        ro = col.collect(240)
        ro2 = col.collect(60)  # the episodes continue across batches
    finally:
        graph.close()
        assert sim.stop() == 0, sim.text()

    ref = MultiRobotSim([resolve_scenario(str(scen))] * 3, seed=5, mode="train")
    obs = ref.reset()
    steps = [(ro, t) for t in range(ro.steps)] + [(ro2, t) for t in range(ro2.steps)]
    assert len(sent) == len(steps)
    pos = {id(ro): 0, id(ro2): 0}
    tpos = {id(ro): 0, id(ro2): 0}
    seen = {"trunc": 0, "term": 0, "reset": 0}
    scan_err = 0.0
    for (r, t), a in zip(steps, sent):
        acting = ref.active & ref.controlled
        np.testing.assert_array_equal(r.valid[t], acting)
        k = int(acting.sum())
        sl = slice(pos[id(r)], pos[id(r)] + k)
        scan_err = max(scan_err, float(np.abs(r.scans[sl] - obs.scans[acting]).max()))
        np.testing.assert_allclose(r.goal[sl], obs.goal[acting], atol=2e-6)
        np.testing.assert_array_equal(r.vel[sl], obs.vel[acting])
        np.testing.assert_array_equal(r.actions[sl], a.astype(np.float32))
        pos[id(r)] += k
        actions = np.zeros((ref.num_robots, 2))
        actions[acting] = a
        obs, rew, term, trunc, info = ref.step(actions)
        np.testing.assert_array_equal(r.rewards[t][acting], rew[acting].astype(np.float64))
        np.testing.assert_array_equal(r.terminated[t], term & acting)
        np.testing.assert_array_equal(r.truncated[t], trunc & acting)
        for i in np.flatnonzero(trunc & acting):
            j = tpos[id(r)]
            fo = info["final_obs"]
            scan_err = max(scan_err, float(np.abs(r.trunc_scans[j] - fo.scans[i]).max()))
            np.testing.assert_allclose(r.trunc_goal[j], fo.goal[i], atol=2e-6)
            np.testing.assert_array_equal(r.trunc_vel[j], fo.vel[i])
            tpos[id(r)] += 1
        seen["trunc"] += int(trunc.sum())
        seen["term"] += int(term.sum())
        seen["reset"] += len(info["reset_groups"])
        if r is ro and t == ro.steps - 1:  # the observation after the batch
            cont = ro.valid[-1] & ~ro.terminated[-1] & ~ro.truncated[-1]
            np.testing.assert_allclose(ro.last_scans[cont], obs.scans[cont], atol=1e-5)
            np.testing.assert_allclose(ro.last_goal[cont], obs.goal[cont], atol=2e-6)
    assert pos[id(ro)] == ro.num_samples and pos[id(ro2)] == ro2.num_samples
    assert tpos[id(ro)] == len(ro.trunc_scans)
    # scans: REP 117 maps readings within 4 um of range_max to "no hit" (4.0 m)
    assert scan_err <= 1e-5
    assert seen["trunc"] > 0 and seen["term"] > 0 and seen["reset"] >= 3, seen
    # and the batch goes through the shared GAE / normaliser code
    cfg = PPOConfig(mode="fast", t_max=240)
    batch = col.make_batch(ro, ValueNet(seed=0), cfg)
    assert len(batch) == ro.num_samples and np.isfinite(batch.advantages.numpy()).all()
    ep = ro.stats.counts.sum()
    assert ep == seen_episodes(ro) and ep > 0


def seen_episodes(ro):
    return int((ro.terminated | ro.truncated).sum())


# ---------------------------------------------------------------------------- two sims, one dies
def test_two_simulators_one_killed_mid_rollout(tmp_path):
    from drl_maca.rl.config import PPOConfig
    from drl_maca.rl.network import ValueNet
    from drl_maca.rl.ppo import PPOLearner

    sims = [NodeProcess("drl_maca.ros.sim_node", sim_args(f"/s{k}", OPEN, seed=k, groups=3),
                        tmp_path / f"sim{k}.log") for k in range(2)]
    graph = Graph()
    try:
        col, _ = make_collector(graph, ["/s0", "/s1"], sim_timeout=3.0)
        assert col.num_robots == 6 and col.group_names == ["random_open"] * 6
        ro = col.collect(150)
        assert ro.valid[:, :3].any() and ro.valid[:, 3:].any()  # both simulators feed the batch
        assert col.dropped == 0
        # SIGKILL simulator 1 while the next batch is being collected: right after the 20th
        # command of this batch to it (~100 steps are needed), not after a wall-clock delay,
        # which a fast machine can finish the batch within
        (link1,) = [lk for lk in col.links if lk.name == "/s1"]
        publish, sent = link1.publish, []

        def publish_then_kill(rows, actions):
            publish(rows, actions)
            sent.append(1)
            if len(sent) == 20:
                sims[1].kill()

        link1.publish = publish_then_kill
        t0 = time.monotonic()
        ro = col.collect(600)
        link1.publish = publish
        assert len(sent) >= 20, "the batch ended before simulator 1 was killed"
        assert col.dropped == 1, "the dead simulator was not dropped"
        assert time.monotonic() - t0 < 120
        v1 = ro.valid[:, 3:]
        last = np.flatnonzero(v1.any(axis=1))
        assert len(last), "simulator 1 contributed nothing before it was killed"
        cut = last[-1]
        assert not v1[cut + 1:].any()  # nothing from the dead simulator after the cut
        # every episode of the dead simulator ends at the cut: terminated, truncated (cut)
        ended = ro.terminated[cut, 3:] | ro.truncated[cut, 3:]
        assert np.all(ended[v1[cut]])
        assert ro.valid[cut + 1:, :3].any()  # the live simulator went on
        assert ro.num_samples > 600 and len(ro.trunc_scans) == int(ro.truncated.sum())
        # the batch is consistent: GAE accepts it, the PPO update runs on it
        cfg = PPOConfig(mode="fast", t_max=600, epochs_policy=1, epochs_value=1,
                        minibatch_size=128, bf16=False)
        value = ValueNet(seed=0)
        batch = col.make_batch(ro, value, cfg)
        assert np.isfinite(batch.advantages.numpy()).all()
        stats = PPOLearner(col.policy, value, cfg).update(batch, np.random.default_rng(0))
        assert np.isfinite(stats["policy_loss"]) and np.isfinite(stats["value_loss"])
        # and collection continues with the remaining simulator only
        ro = col.collect(100)
        assert ro.valid[:, :3].any() and not ro.valid[:, 3:].any()
        # a new sim_node process in the dead one's namespace is taken back
        sims.append(NodeProcess("drl_maca.ros.sim_node", sim_args("/s1", OPEN, seed=7, groups=3),
                                tmp_path / "sim1b.log"))
        for _ in range(20):
            ro = col.collect(100)
            if ro.valid[:, 3:].any():
                break
        assert ro.valid[:, 3:].any() and ro.valid[:, :3].any(), sims[-1].text()
        assert col.joins == 3 and col.dropped == 1
        cfg_b = cfg.replace(t_max=100)
        assert np.isfinite(col.make_batch(ro, value, cfg_b).advantages.numpy()).all()
    finally:
        graph.close()
        for s in sims:
            s.stop()


# ---------------------------------------------------------------------------- trainer_node
TRAIN_OVERRIDES = ("t_max=400 epochs_policy=2 epochs_value=1 minibatch_size=128 bf16=false "
                   "threads=1 checkpoint_every=2")


def trainer_args(out, namespaces, iterations, overrides=TRAIN_OVERRIDES, resume=False, extra=()):
    return ["-p", f"namespaces:=[{', '.join(namespaces)}]", "-p", f"out:={out}",
            "-p", f"iterations:={iterations}", "-p", f"overrides:={overrides}",
            "-p", "tensorboard:=false", "-p", f"resume:={'true' if resume else 'false'}",
            "-p", "sim_timeout:=20.0", *extra]


def read_progress(path):
    if not Path(path).is_file():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("iteration", "").isdigit()]


def wait_for(cond, timeout, period=0.5):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(period)
    return bool(cond())


def test_trainer_node_rejects_a_missing_out(tmp_path):
    node = NodeProcess("drl_maca.ros.trainer_node", ["-p", "iterations:=1"], tmp_path / "t.log",
                       limit=120)
    assert node.proc.wait(120) == 2, node.text()
    assert "invalid configuration" in node.text() and "out" in node.text()


def test_trainer_node_refuses_what_sim_node_decides_before_waiting_for_it(tmp_path):
    """The scanner's errors are sim_node's parameters: a PPOConfig that sets them is refused at
    start-up (no simulator runs here), with what to do instead."""
    node = NodeProcess("drl_maca.ros.trainer_node",
                       ["-p", f"out:={tmp_path / 'run'}", "-p", "overrides:=scan_dropout=0.02",
                        "-p", "discovery_timeout:=300.0"], tmp_path / "t.log", limit=120)
    assert node.proc.wait(120) == 2, node.text()
    assert "invalid configuration" in node.text() and "scan_noise / scan_dropout parameters" in node.text()
    from drl_maca.rl.config import PPOConfig
    from drl_maca.ros.trainer_node import check_topic_config

    check_topic_config(PPOConfig(mode="fast"))  # the paper's observation: accepted
    with pytest.raises(ValueError, match="anchor_kl"):  # no --init model to anchor to
        check_topic_config(PPOConfig(mode="fast", anchor_kl=1.0))
    with pytest.raises(ValueError, match="collision_reward -15"):  # sim_node's reward is the paper's
        check_topic_config(PPOConfig(mode="fast", collision_reward=-30.0))
    with pytest.raises(ValueError, match="progress euclidean"):  # sim_node's progress: the straight line
        check_topic_config(PPOConfig(mode="fast", progress="geodesic"))


def test_trainer_node_sigkill_then_resume(tmp_path):
    from drl_maca.rl import checkpoint as ckpt
    from drl_maca.rl.model_io import load_model

    out = tmp_path / "run"
    sim = NodeProcess("drl_maca.ros.sim_node", sim_args("/r0", OPEN, seed=3, groups=4),
                      tmp_path / "sim.log", limit=900)
    try:
        tr = NodeProcess("drl_maca.ros.trainer_node", trainer_args(out, ["/r0"], 50),
                         tmp_path / "trainer1.log", limit=900)
        assert wait_for(lambda: len(read_progress(out / "progress.csv")) >= 2 or not tr.alive(),
                        600), tr.text()
        assert tr.alive(), tr.text()
        time.sleep(1.0)  # into the next iteration's rollout
        tr.kill()  # SIGKILL
        done = json.loads(ckpt.load_checkpoint(out / "checkpoint.pt")["meta_json"])["iteration"]
        assert done >= 2
        total = done + 2
        tr2 = NodeProcess("drl_maca.ros.trainer_node",
                          trainer_args(out, ["/r0"], total, resume=True),
                          tmp_path / "trainer2.log", limit=900)
        assert tr2.proc.wait(600) == 0, tr2.text()
        assert f"resumed at iteration {done}" in tr2.text()
        rows = read_progress(out / "progress.csv")
        assert [int(r["iteration"]) for r in rows] == list(range(1, total + 1))
        steps = [int(r["robot_steps"]) for r in rows]
        assert all(b > a for a, b in zip(steps, steps[1:]))
        meta = json.loads(ckpt.load_checkpoint(out / "checkpoint.pt")["meta_json"])
        assert meta["iteration"] == total and meta["transport"] == "ros"
        m = load_model(out / "model")
        assert m.meta["iterations"] == total and m.meta["robot_steps"] == steps[-1]
        assert m.meta["transport"]["namespaces"] == ["/r0"]
        # the laser where sim_node has it (its default), not the 0.08 m of config/ppo_fast.yaml
        assert m.laser["offset"] == 0.04 and meta["config"]["laser_offset"] == 0.04
    finally:
        sim.stop()


def _actor(source):
    """Deterministic actor of a model directory or of a checkpoint.pt."""
    from drl_maca.rl import checkpoint as ckpt
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer
    from drl_maca.rl.policy import LearnedPolicy

    if Path(source).is_dir():
        return LearnedPolicy(source, deterministic=True, backend="torch")
    saved = ckpt.load_checkpoint(source)
    policy, norm = PolicyNet(), ObsNormalizer()
    policy.load_state_dict(saved["policy"])
    norm.load_state_dict(ckpt.tensor_dict_to_arrays(saved["normalizer"]))
    return LearnedPolicy.from_modules(policy, norm, deterministic=True, backend="torch")


def evaluate(source, seeds, groups=16):
    """Deterministic success rate (arrived / robot-episodes), in-process, on the training task
    (one robot per open area, goals 1.5-3 m), of a model directory or a checkpoint."""
    from drl_maca.sim import MultiRobotSim
    from drl_maca.sim.scenarios import get_generator

    actor = _actor(source)
    gen = get_generator("random_open", 1, side=5.0, min_trip=1.5, max_trip=3.0)
    arrived = total = 0
    for seed in seeds:
        sim = MultiRobotSim([gen] * groups, seed=seed, mode="eval")
        obs = sim.reset()
        while not sim.all_done:
            obs, *_ = sim.step(actor.act(obs.scans, obs.goal, obs.vel))
        arrived += int(np.sum(sim.outcome[sim.controlled] == 1))
        total += int(np.sum(sim.controlled))
    return arrived / total


LEARN_OVERRIDES = ("t_max=2000 epochs_policy=10 epochs_value=5 minibatch_size=128 "
                   "lr_policy=1e-3 lr_value=1e-3 clip_range=0.2 fast_kl_stop=0.05 "
                   "max_grad_norm=0.5 value_target=gae bf16=false threads=1 checkpoint_every=1000")


@pytest.mark.timeout(1800)
def test_learning_through_topics_two_simulators(tmp_path):
    """Real learning from scratch through topics: 16 one-robot open areas (goals 1.5-3 m, random
    headings) in two sim_nodes, trainer_node in fast mode (the in-process learning test's
    settings). After every iteration the test evaluates checkpoint.pt deterministically
    (32 robot-episodes); at >= 0.9 it stops the trainer with SIGINT (which saves the model).
    The random-init policy almost never arrives; the saved model, evaluated on other seeds
    (96 robot-episodes), must reach >= 0.8."""
    from drl_maca.rl import checkpoint as ckpt
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet, ValueNet
    from drl_maca.rl.normalizer import ObsNormalizer

    save_model(tmp_path / "init", PolicyNet(seed=0), ValueNet(seed=0), ObsNormalizer(), {})
    start = evaluate(tmp_path / "init", seeds=range(100, 102))
    out = tmp_path / "run"
    sims = [NodeProcess("drl_maca.ros.sim_node", sim_args(f"/l{k}", OPEN, seed=10 + k, groups=8),
                        tmp_path / f"sim{k}.log", limit=1800) for k in range(2)]
    tr = NodeProcess("drl_maca.ros.trainer_node",
                     trainer_args(out, ["/l0", "/l1"], 80, overrides=LEARN_OVERRIDES),
                     tmp_path / "trainer.log", limit=1800, kill_after=120)
    t0 = time.monotonic()
    curve = []
    try:
        while tr.alive() and time.monotonic() - t0 < 1600:
            time.sleep(2.0)
            path = out / "checkpoint.pt"
            if not path.is_file():
                continue
            try:
                it = json.loads(ckpt.load_checkpoint(path)["meta_json"])["iteration"]
            except ckpt.CheckpointError:  # being replaced: next time
                continue
            if curve and curve[-1][0] == it:
                continue
            curve.append((it, round(time.monotonic() - t0), evaluate(path, seeds=range(100, 102))))
            if curve[-1][2] >= 0.9:
                break
        assert tr.alive(), tr.text()
        tr.signal(signal.SIGINT)
        assert tr.proc.wait(300) == 0, tr.text()
    finally:
        for s in sims:
            s.stop()
        if tr.alive():
            tr.kill()
    rows = read_progress(out / "progress.csv")
    final = evaluate(out / "model", seeds=range(200, 206))
    print(f"\nlearning over topics: {len(rows)} iterations, {rows[-1]['robot_steps']} robot-steps, "
          f"{time.monotonic() - t0:.0f} s; (iteration, wall s, deterministic success): {curve}; "
          f"train success (stochastic) {[r['success'][:4] for r in rows]}; "
          f"final deterministic success {start:.2f} -> {final:.2f}")
    assert "interrupted" in tr.text()
    assert start <= 0.1
    first = float(rows[0]["success"]) if rows[0]["success"] not in ("", "nan") else 0.0
    assert first <= 0.1
    assert final >= 0.8
