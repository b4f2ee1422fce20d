"""Training rollouts over ROS topics: :class:`TopicCollector` drives one or several ``sim_node``
processes (``sim_mode:=train``, ``mode:=lockstep``) with the shared stochastic policy.

It produces exactly what the in-process :class:`~drl_maca.rl.rollout.RolloutCollector` produces
-- a :class:`~drl_maca.rl.rollout.Rollout` of a (T, N) grid over the robots of all simulators
-- and inherits the inference backend, the Gaussian sampling and the PPO batch (values, GAE,
normaliser) from :class:`~drl_maca.rl.rollout.PolicySampler`, so the update is the same code.

Protocol (per simulator, namespace ``ns``; topics of :mod:`drl_maca.ros.sim_node`):

* ``ns/sim_info`` (latched JSON): robot count, groups, laser, ``session`` (new per process).
* after every step the simulator publishes ``robot_<i>/step_info`` (reward, terminated,
  truncated, outcome) of every robot that acted, then ``odom`` + ``scan`` of every robot, then
  ``ns/train_step`` (latched JSON): the stamp step ``k`` of that observation, the robots that
  must act on it (``active``), the robots whose episode begins with it (``new``, after an
  auto-reset; their new ``goal_pose`` carries the same stamp) and ``final_step``, the stamp at
  which the re-drawn robots' *final* observation (before the re-draw) was published.
* the collector answers every active robot with one ``cmd_vel``; the lockstep simulator steps
  when all have answered (it waits forever in train mode, e.g. during a PPO update).

One global step: wait until every live simulator's observation is complete, one batched policy
call over all acting robots of all simulators, publish the commands, wait for every simulator's
results. Observations are built as the simulator builds them (:func:`msgs.push_scan`,
:func:`msgs.goal_vel_obs`: 3-scan stack, goal in polar coordinates, velocity).

Simulators that stop answering: if a simulator sends nothing for ``sim_timeout`` seconds while
its results are due, it is dropped: the samples of its unanswered step are discarded and each of
its robots' episodes is cut at the previous step, bootstrapped with V of the observation the
robot was about to act on (the same rule as a batch that ends mid-episode; in the grid this is a
``truncated`` cell), so the batch stays consistent. Training goes on with the others; a dropped
simulator that publishes again (restarted, or only slow) is taken back.

Joining (a trainer that starts or restarts while the simulators run): episodes already under
way are driven but not recorded (the collector has not seen their scan history); recording
starts with each robot's next episode. A robot whose command for the current stamp came from a
previous trainer gets no scan again (the simulator re-publishes only unanswered scans), so it
is never answered twice.
"""
from __future__ import annotations

import json
import math
import time
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np

from drl_maca.rl.rollout import OUTCOMES, EpisodeStats, PolicySampler, Rollout

from . import msgs, qos

#: Keys of ``sim_info`` that must match the trainer's simulator constants.
COMPAT_KEYS = ("dt", "v_max", "w_max", "frames")


def normalize_namespace(ns: str) -> str:
    """``"sim0"``, ``"/sim0/"`` -> ``"/sim0"``; ``""`` or ``"/"`` -> ``""`` (root)."""
    ns = str(ns).strip().strip("/")
    return f"/{ns}" if ns else ""


class SimLink:
    """One simulator as the trainer sees it: subscriptions, received messages, episode state."""

    def __init__(self, node, namespace: str, logger=None):
        from std_msgs.msg import String

        self.node = node
        self.ns = normalize_namespace(namespace)
        self.name = self.ns or "/"
        self.log = logger or node.get_logger()
        self.info: Optional[dict] = None
        self.n = 0
        self.offset = 0          # first column in the global grid
        self.group_offset = 0    # first global group index
        self.last_rx = -math.inf
        self.state = "down"      # down | first | ready | pending
        self.dirty = True
        self._ts: Optional[dict] = None     # latest train_step of the current session
        self._session: Optional[str] = None  # session the episode state belongs to
        self.node.create_subscription(String, f"{self.ns}/sim_info", self._on_info, qos.EPISODE)
        self.node.create_subscription(String, f"{self.ns}/train_step", self._on_train_step,
                                      qos.TRAIN_STEP)

    # ------------------------------------------------------------------ graph
    def _on_info(self, msg) -> None:
        try:
            info = json.loads(msg.data)
            if self.info is None:
                if info.get("sim_mode") != "train" or info.get("mode") != "lockstep":
                    self.log.error(f"{self.name}: sim_node runs sim_mode {info.get('sim_mode')} / "
                                   f"mode {info.get('mode')}; training needs sim_mode train, mode "
                                   "lockstep: ignored")
                    return
                self.info = info
                self._build(int(info["num_robots"]))
            elif info["session"] != self.info["session"]:
                if int(info["num_robots"]) != self.n:
                    self.log.error(f"{self.name}: restarted with {info['num_robots']} robots "
                                   f"instead of {self.n}: ignored")
                    return
                self.info = info
            self.last_rx = time.monotonic()
            self.dirty = True
        except Exception as exc:  # noqa: BLE001 -- never die on a message
            self.log.error(f"{self.name}: bad sim_info: {exc}")

    def _build(self, n: int) -> None:
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import LaserScan
        from std_msgs.msg import Float32MultiArray

        info = self.info
        self.n = n
        self.dt = float(info["dt"])
        laser = info.get("laser", {})
        self.spec = msgs.LaserSpec.from_model(laser)
        self.resampler = msgs.ScanResampler(self.spec)
        self.frames = int(info.get("frames", 3))
        self.v_max, self.w_max = float(info["v_max"]), float(info["w_max"])
        self.controlled = np.asarray(info["controlled"], dtype=bool)
        self.group = np.asarray(info["group"], dtype=np.int64)
        self.group_names = list(info["group_names"])
        self.scans: List[Dict[int, object]] = [dict() for _ in range(n)]
        self.odoms: List[Dict[int, msgs.Odom]] = [dict() for _ in range(n)]
        self.goals: List[Dict[int, tuple]] = [dict() for _ in range(n)]
        self.infos: Dict[int, Dict[int, tuple]] = {}
        self.cmd_pubs = []
        self._twist = Twist()
        for i in range(n):
            base = f"{self.ns}/robot_{i}"
            self.node.create_subscription(LaserScan, f"{base}/scan",
                                          lambda m, i=i: self._on_scan(i, m), qos.TRAIN_SENSOR_SUB)
            self.node.create_subscription(Odometry, f"{base}/odom",
                                          lambda m, i=i: self._on_odom(i, m), qos.TRAIN_SENSOR_SUB)
            self.node.create_subscription(PoseStamped, f"{base}/goal_pose",
                                          lambda m, i=i: self._on_goal(i, m), qos.GOAL_LATCHED)
            self.node.create_subscription(Float32MultiArray, f"{base}/step_info",
                                          lambda m, i=i: self._on_step_info(i, m), qos.STEP_INFO)
            self.cmd_pubs.append(self.node.create_publisher(Twist, f"{base}/cmd_vel", qos.CMD))
        f, b = self.frames, self.spec.num_beams
        self.stack = np.zeros((n, f, b), dtype=np.float32)
        self.goal_xy = np.zeros((n, 2))
        self.recorded = np.zeros(n, dtype=bool)
        self.ep_return = np.zeros(n)
        self.ep_length = np.zeros(n, dtype=np.int64)
        self.obs_goal = np.zeros((n, 2), dtype=np.float32)
        self.obs_vel = np.zeros((n, 2), dtype=np.float32)
        self.act_rows = np.zeros(0, dtype=np.int64)  # robots to command at self.k
        self.k = None            # stamp step of the observation acted on / to act on
        self.cmd_rows = np.zeros(0, dtype=np.int64)
        self.cmd_actions = np.zeros((0, 2))
        self.straggle = np.zeros(n, dtype=bool)

    def _key(self, stamp) -> int:
        return int(round(msgs.stamp_to_sec(stamp) / self.dt))

    def _on_scan(self, i: int, m) -> None:
        self.scans[i][self._key(m.header.stamp)] = m
        self.last_rx = time.monotonic()
        self.dirty = True

    def _on_odom(self, i: int, m) -> None:
        try:
            self.odoms[i][self._key(m.header.stamp)] = msgs.odom_from_msg(m)
        except ValueError as exc:
            self.log.error(f"{self.name}/robot_{i}: unusable odometry: {exc}",
                           throttle_duration_sec=2.0)
        self.last_rx = time.monotonic()
        self.dirty = True

    def _on_goal(self, i: int, m) -> None:
        _frame, x, y, stamp = msgs.goal_from_msg(m)
        self.goals[i][int(round(stamp / self.dt))] = (x, y)
        self.last_rx = time.monotonic()
        self.dirty = True

    def _on_step_info(self, i: int, m) -> None:
        d = m.data  # step, reward, arrival, progress, collision, rotation, term, trunc, outcome
        self.infos.setdefault(int(round(d[0])), {})[i] = (float(d[1]), d[6] > 0.5, d[7] > 0.5,
                                                          int(round(d[8])))
        self.last_rx = time.monotonic()
        self.dirty = True

    def _on_train_step(self, m) -> None:
        try:
            ts = json.loads(m.data)
        except ValueError:
            return
        self._ts_raw = ts
        self.last_rx = time.monotonic()
        self.dirty = True

    @property
    def latest(self) -> Optional[dict]:
        """The newest train_step of the simulator's current session."""
        ts = getattr(self, "_ts_raw", None)
        if ts is None or self.info is None or ts.get("session") != self.info["session"]:
            return None
        return ts

    # ------------------------------------------------------------------ episode state
    def reset_state(self) -> None:
        """Forget everything about the simulator's episodes (joining, or re-joining)."""
        if self._session is not None and self._session != self.info["session"]:
            # a restarted simulator counts its stamps from 0 again: what is newer than its
            # current stamp belongs to the previous process
            now = int(self.latest["step"]) if self.latest is not None else -1
            for dicts in (self.scans, self.odoms, self.goals):
                for d in dicts:
                    for key in [k for k in d if k > now]:
                        del d[key]
            for key in [k for k in self.infos if k > now]:
                del self.infos[key]
        self._session = self.info["session"]
        self.recorded[:] = False
        self.ep_return[:] = 0.0
        self.ep_length[:] = 0
        self.k = None
        self.cmd_rows = np.zeros(0, dtype=np.int64)
        self.straggle[:] = False
        self.state = "first"
        self.first_since = time.monotonic()

    def prune(self, keep_from: int) -> None:
        """Forget messages older than stamp step ``keep_from`` (but each robot's newest goal)."""
        for dicts in (self.scans, self.odoms, self.goals):
            for d in dicts:
                if not d:
                    continue
                newest = max(d)
                for key in [k for k in d if k < keep_from and k != newest]:
                    del d[key]
        for key in [k for k in self.infos if k <= keep_from]:
            del self.infos[key]

    def has_obs(self, i: int, k: int) -> bool:
        return k in self.scans[i] and k in self.odoms[i]

    def ranges(self, i: int, k: int) -> np.ndarray:
        return msgs.scan_to_model(self.scans[i][k], self.resampler, 1.0)

    def goal_at(self, i: int, k: int):
        """The goal of robot i's episode that began at stamp step k (None if not received)."""
        return self.goals[i].get(k)

    def observe(self, i: int, k: int, fresh: bool) -> None:
        """Push robot i's scan of stamp k into its stack; goal and velocity from its odometry."""
        msgs.push_scan(self.stack[i], self.ranges(i, k), fresh)
        g, v = msgs.goal_vel_obs(self.goal_xy[i, 0], self.goal_xy[i, 1], self.odoms[i][k],
                                 self.v_max, self.w_max)
        self.obs_goal[i] = g
        self.obs_vel[i] = v

    def publish(self, rows: np.ndarray, actions: np.ndarray) -> None:
        for i, (v, w) in zip(rows.tolist(), actions.tolist()):
            self.cmd_pubs[i].publish(msgs.twist(v, w, self._twist))


class TopicCollector(PolicySampler):
    """Collects PPO batches from sim_node processes over ROS topics (module doc).

    Args:
        node: the rclpy node that owns the subscriptions (trainer_node).
        executor: an executor the node was added to (spun while waiting).
        namespaces: the simulators' namespaces.
        policy, normalizer, rng, backend, threads: see :class:`PolicySampler`.
        sim_timeout: drop a simulator that sent nothing for this long while due [s].
        sync_window: when joining a running simulator, wait this long for the scans of every
            active robot before answering the ones that came [s].
        should_stop: callable; True makes the waits raise KeyboardInterrupt.
    """

    def __init__(self, node, executor, links: Sequence[SimLink], policy, normalizer, rng,
                 backend: str = "auto", threads: Optional[int] = None, sim_timeout: float = 10.0,
                 sync_window: float = 2.0, should_stop: Optional[Callable[[], bool]] = None):
        super().__init__(policy, normalizer, rng, backend=backend, threads=threads)
        self.node = node
        self.executor = executor
        self.links = [lk for lk in links if lk.info is not None]
        if not self.links:
            raise RuntimeError("no simulator to train with")
        self.sim_timeout = float(sim_timeout)
        self.sync_window = float(sync_window)
        self.should_stop = should_stop or (lambda: False)
        self.log = node.get_logger()
        off = goff = 0
        for lk in self.links:
            lk.offset, lk.group_offset = off, goff
            off += lk.n
            goff += len(lk.group_names)
        self.num_robots = off
        self.group_names = [g for lk in self.links for g in lk.group_names]
        self.group_of = np.concatenate([lk.group + lk.group_offset for lk in self.links])
        lk0 = self.links[0]
        self.frames, self.num_beams = lk0.frames, lk0.spec.num_beams
        self.dropped = 0   # simulator drop events (for logs and tests)
        self.joins = 0     # simulator joins (the first ones included)

    # ------------------------------------------------------------------ spinning
    def _spin(self, timeout: float = 0.005) -> None:
        if self.should_stop():
            raise KeyboardInterrupt
        self.executor.spin_once(timeout_sec=timeout)

    def _poll_links(self) -> None:
        """Join / re-join simulators, partial first answers, stragglers, time-outs."""
        now = time.monotonic()
        for lk in self.links:
            if not lk.dirty and lk.state not in ("first", "pending"):
                continue
            ts = lk.latest
            if lk.state == "down":
                if ts is not None and lk.last_rx > getattr(lk, "down_since", -math.inf) \
                        and (lk.k is None or lk._session != lk.info["session"] or ts["step"] > lk.k):
                    lk.reset_state()
                    self.joins += 1
                    self.log.info(f"{lk.name}: simulator joined at step {ts['step']}")
                else:
                    continue
            if lk.state == "first":
                self._try_first(lk, ts, now)
            elif lk.state == "pending":
                if lk.straggle.any():
                    self._answer_stragglers(lk)
                if lk.dirty:
                    lk.dirty = False
                    if self._try_results(lk):
                        continue
                if now - max(lk.wait_since, lk.last_rx) > self.sim_timeout:
                    self._drop(lk)

    def _try_first(self, lk: SimLink, ts: Optional[dict], now: float) -> None:
        """A simulator just joined: act on its current stamp when its observation is complete
        (fresh stacks; only robots whose episode begins now are recorded), or, after the sync
        window, on the robots whose scans came (a previous trainer answered the others)."""
        lk.dirty = False
        if ts is None:
            return
        k = int(ts["step"])
        active = np.asarray(ts["active"], dtype=np.int64)
        new = np.zeros(lk.n, dtype=bool)
        new[np.asarray(ts["new"], dtype=np.int64)] = True
        have = np.array([lk.has_obs(i, k) and (not new[i] or lk.goal_at(i, k) is not None)
                         for i in active], dtype=bool)
        if not have.any() or (not have.all() and now - lk.first_since < self.sync_window):
            return
        rows = active[have]
        for i in rows:
            lk.goal_xy[i] = lk.goal_at(i, k) if new[i] else lk.goal_at(i, max(lk.goals[i])) \
                if lk.goals[i] else (0.0, 0.0)
            lk.observe(i, k, fresh=True)
            lk.recorded[i] = bool(new[i] and have.all())
            lk.ep_return[i] = 0.0
            lk.ep_length[i] = 0
        lk.k = k
        lk.act_rows = rows
        lk.straggle[:] = False
        lk.straggle[active[~have]] = True
        lk.state = "ready"

    def _answer_stragglers(self, lk: SimLink) -> None:
        """Partial first step: answer (unrecorded) the robots whose scans come late."""
        for i in np.flatnonzero(lk.straggle):
            if lk.has_obs(i, lk.k) and lk.goals[i]:
                lk.goal_xy[i] = lk.goals[i][max(lk.goals[i])]
                lk.observe(i, lk.k, fresh=True)
                mean = self._policy_mean(lk.stack[i:i + 1], lk.obs_goal[i:i + 1],
                                         lk.obs_vel[i:i + 1])
                a, _ = self._sample(mean)
                lk.publish(np.array([i]), a)
                lk.straggle[i] = False
                lk.recorded[i] = False

    def _try_results(self, lk: SimLink) -> bool:
        """The results of the step commanded at ``lk.k``: complete? then process them."""
        ts = lk.latest
        if ts is None or int(ts["step"]) <= lk.k:
            return False
        k1 = int(ts["step"])
        infos = lk.infos.get(lk.k + 1, {})
        C = lk.cmd_rows
        if any(int(i) not in infos for i in C):
            return False
        new = np.zeros(lk.n, dtype=bool)
        new[np.asarray(ts["new"], dtype=np.int64)] = True
        fk = ts.get("final_step")
        active = np.asarray(ts["active"], dtype=np.int64)
        for i in C:
            if new[i]:
                if fk is None or not lk.has_obs(i, fk):
                    return False
            elif not lk.has_obs(i, k1):
                return False
        for i in active:
            if not lk.has_obs(i, k1) or (new[i] and lk.goal_at(i, k1) is None):
                return False
        # ---- complete: rewards and flags of the commanded robots, next observations
        n = lk.n
        res = {"reward": np.zeros(n), "term": np.zeros(n, bool), "trunc": np.zeros(n, bool),
               "outcome": np.zeros(n, np.int64), "rows": C, "recorded": lk.recorded[C].copy(),
               "trunc_obs": {}}
        cmd = np.zeros(n, dtype=bool)
        cmd[C] = True
        for i in C:
            r, term, trunc, oc = infos[int(i)]
            res["reward"][i], res["term"][i], res["trunc"][i], res["outcome"][i] = r, term, trunc, oc
            lk.observe(i, fk if new[i] else k1, fresh=False)
            if trunc and lk.recorded[i]:
                res["trunc_obs"][int(i)] = (lk.stack[i].copy(), lk.obs_goal[i].copy(),
                                            lk.obs_vel[i].copy())
            if term or trunc:
                lk.recorded[i] = False  # until its next episode begins
        for i in active:
            if new[i]:
                lk.goal_xy[i] = lk.goal_at(i, k1)
                lk.observe(i, k1, fresh=True)
                lk.recorded[i] = True
            elif not cmd[i]:  # answered by a previous trainer: history unknown
                lk.goal_xy[i] = lk.goals[i][max(lk.goals[i])]
                lk.observe(i, k1, fresh=True)
                lk.recorded[i] = False
        lk.results = res
        lk.k = k1
        lk.act_rows = active
        lk.straggle[:] = False
        lk.state = "ready"
        lk.prune(k1)
        return True

    def _drop(self, lk: SimLink) -> None:
        self.log.warning(f"{lk.name}: no answer from the simulator for {self.sim_timeout:g} s: "
                         "dropped (its unanswered step is discarded, its episodes are cut)")
        lk.state = "down"
        lk.down_since = time.monotonic()
        lk.results = None
        self.dropped += 1

    # ------------------------------------------------------------------ collection
    def wait_ready(self, timeout: float) -> bool:
        """Spin until at least one simulator can act (and none is still joining within its
        sync window); False after ``timeout``."""
        end = time.monotonic() + timeout
        while True:
            self._poll_links()
            ready = [lk for lk in self.links if lk.state == "ready"]
            joining = [lk for lk in self.links if lk.state == "first"
                       and time.monotonic() - lk.first_since < self.sync_window
                       and lk.latest is not None]
            if ready and not joining:
                return True
            if time.monotonic() > end:
                return bool(ready)
            self._spin()

    def collect(self, t_max: int) -> Rollout:
        """Drive the simulators until more than ``t_max`` valid samples were collected."""
        t0 = time.perf_counter()
        self._prepare_actor()
        self._noise()
        N, G = self.num_robots, len(self.group_names)
        f, b = self.frames, self.num_beams
        counts = np.zeros((G, len(OUTCOMES)), dtype=np.int64)
        ep_returns: List[float] = []
        group_returns: List[List[float]] = [[] for _ in range(G)]
        lengths: List[int] = []
        rewards, valids, terms, truncs = [], [], [], []
        samples = []
        trunc_obs: Dict[tuple, tuple] = {}
        total = steps = 0
        idle_limit = 3.0 * self.sim_timeout + self.sync_window
        while total <= t_max:
            if not self.wait_ready(idle_limit):
                raise RuntimeError(f"no simulator answered for {idle_limit:g} s "
                                   f"({', '.join(lk.name + ': ' + lk.state for lk in self.links)})"
                                   "; nothing to train with")
            # ---- one batched policy call over every acting robot of every ready simulator
            acting = [lk for lk in self.links if lk.state == "ready"]
            obs_s = np.concatenate([lk.stack[lk.act_rows] for lk in acting])
            obs_g = np.concatenate([lk.obs_goal[lk.act_rows] for lk in acting])
            obs_v = np.concatenate([lk.obs_vel[lk.act_rows] for lk in acting])
            if len(obs_s):
                a, logp = self._sample(self._policy_mean(obs_s, obs_g, obs_v))
            else:
                a, logp = np.zeros((0, 2)), np.zeros(0)
            staged = {}
            pos = 0
            now = time.monotonic()
            for lk in acting:
                k = len(lk.act_rows)
                rows = lk.act_rows
                sl = slice(pos, pos + k)
                staged[id(lk)] = (rows, lk.recorded[rows].copy(), obs_s[sl], obs_g[sl], obs_v[sl],
                                  a[sl], logp[sl])
                lk.cmd_rows = rows
                lk.results = None
                lk.state = "pending"
                lk.wait_since = now
                lk.publish(rows, a[sl])
                pos += k
            # ---- wait for every commanded simulator's results (or its time-out)
            while any(lk.state == "pending" for lk in acting):
                self._poll_links()
                if any(lk.state == "pending" for lk in acting):
                    self._spin()
            # ---- the grid row
            rew = np.zeros(N)
            val = np.zeros(N, dtype=bool)
            trm = np.zeros(N, dtype=bool)
            trc = np.zeros(N, dtype=bool)
            for lk in acting:
                rows, rec, o_s, o_g, o_v, a_l, lp_l = staged[id(lk)]
                cols = lk.offset + rows
                res = lk.results
                if res is None:  # dropped: discard this step, cut the episodes one step back
                    if steps > 0:
                        prev_ok = valids[-1][cols] & ~terms[-1][cols] & ~truncs[-1][cols]
                        for j in np.flatnonzero(prev_ok & rec):
                            truncs[-1][cols[j]] = True
                            trunc_obs[(steps - 1, int(cols[j]))] = (o_s[j], o_g[j], o_v[j])
                    lk.recorded[:] = False
                    continue
                kc = cols[rec]
                kr = rows[rec]
                val[kc] = True
                rew[kc] = res["reward"][kr]
                trm[kc] = res["term"][kr]
                trc[kc] = res["trunc"][kr]
                for i in kr.tolist():
                    lk.ep_return[i] += res["reward"][i]
                    lk.ep_length[i] += 1
                    if res["trunc"][i]:
                        trunc_obs[(steps, lk.offset + i)] = res["trunc_obs"][i]
                    if res["term"][i] or res["trunc"][i]:
                        oc = int(res["outcome"][i])
                        g = int(lk.group_offset + lk.group[i])
                        if 1 <= oc <= 4:
                            counts[g, oc - 1] += 1
                        ep_returns.append(float(lk.ep_return[i]))
                        group_returns[g].append(float(lk.ep_return[i]))
                        lengths.append(int(lk.ep_length[i]))
                ended = rows[res["term"][rows] | res["trunc"][rows]]
                lk.ep_return[ended] = 0.0
                lk.ep_length[ended] = 0
                if rec.any():  # rows ascend, links are in column order: (t, column) order
                    samples.append((o_s[rec], o_g[rec], o_v[rec], a_l[rec], lp_l[rec]))
            rewards.append(rew)
            valids.append(val)
            terms.append(trm)
            truncs.append(trc)
            total += int(val.sum())
            steps += 1
        self._session = None

        # ---- flatten the samples in (t, column) order
        if samples:
            sc = np.concatenate([p[0] for p in samples]).astype(np.float32, copy=False)
            gl = np.concatenate([p[1] for p in samples]).astype(np.float32, copy=False)
            vl = np.concatenate([p[2] for p in samples]).astype(np.float32, copy=False)
            ac = np.concatenate([p[3] for p in samples]).astype(np.float32, copy=False)
            lp = np.concatenate([p[4] for p in samples]).astype(np.float64, copy=False)
        else:
            sc = np.zeros((0, f, b), np.float32)
            gl, vl, ac = (np.zeros((0, 2), np.float32) for _ in range(3))
            lp = np.zeros(0)
        keys = sorted(trunc_obs)
        tr = [trunc_obs[key] for key in keys]
        last_s = np.zeros((N, f, b), np.float32)
        last_g = np.zeros((N, 2), np.float32)
        last_v = np.zeros((N, 2), np.float32)
        for lk in self.links:
            if lk.state == "ready":
                cols = lk.offset + lk.act_rows
                last_s[cols] = lk.stack[lk.act_rows]
                last_g[cols] = lk.obs_goal[lk.act_rows]
                last_v[cols] = lk.obs_vel[lk.act_rows]
        ro = Rollout(
            rewards=np.stack(rewards), valid=np.stack(valids), terminated=np.stack(terms),
            truncated=np.stack(truncs), scans=sc, goal=gl, vel=vl, actions=ac, logp=lp,
            trunc_scans=(np.stack([x[0] for x in tr]) if tr else np.zeros((0, f, b), np.float32)),
            trunc_goal=(np.stack([x[1] for x in tr]) if tr else np.zeros((0, 2), np.float32)),
            trunc_vel=(np.stack([x[2] for x in tr]) if tr else np.zeros((0, 2), np.float32)),
            last_scans=last_s, last_goal=last_g, last_vel=last_v,
            stats=EpisodeStats(list(self.group_names), counts, ep_returns, group_returns,
                               lengths),
            steps=steps, num_samples=total,
        )
        ro.collect_s = time.perf_counter() - t0
        return ro

    # ------------------------------------------------------------------ trainer interface
    def state_dict(self) -> dict:
        """Nothing: the simulators' episodes live in other processes (a resumed trainer joins
        them and records from each robot's next episode)."""
        return {}

    def load_state_dict(self, d: dict) -> None:
        pass

    def restart_episodes(self) -> None:
        for lk in self.links:
            if lk.info is not None and lk.state != "down":
                lk.reset_state()
