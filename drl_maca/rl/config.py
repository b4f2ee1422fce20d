"""Hyper-parameters of the multi-robot PPO trainer (paper Algorithm 1 and Table I).

:class:`PPOConfig` holds every knob of training. The fields of the paper's Table I come first,
with the paper's values as defaults; the fields after them are implementation choices the
paper does not state (each says so). A config is built in three layers::

    cfg = PPOConfig.for_stage(stage)          # Table I defaults, lr_theta of the stage
    cfg = cfg.with_yaml("config/ppo_fast.yaml")  # a YAML file (flat mapping, field: value)
    cfg = cfg.with_overrides(["t_max=4000"])  # command-line --set key=value

Unknown keys and ill-typed values raise :class:`ConfigError` naming the key and what to do.

Two update modes (field ``mode``):

``"paper"``
    Algorithm 1 as written: full-batch Adam steps on
    ``L = surrogate - beta*KL - xi*max(0, KL - 2*KL_target)^2`` for up to ``epochs_policy``
    epochs with the early stop ``KL > 4*KL_target``, then ``epochs_value`` full-batch value
    epochs, then the adaptive-beta rule.
``"fast"``
    The same rollout and GAE, but the update is PPO-clip (Schulman et al. 2017, eq. 7) on
    shuffled minibatches (``minibatch_size``), a per-minibatch KL early stop at ``fast_kl_stop``,
    minibatch value epochs, gradient-norm clipping, and a larger learning rate: many more
    parameter updates per pass over the samples than full-batch Adam, so it learns far more per
    CPU second (numbers in ``config/ppo_fast.yaml``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Iterable, Mapping, Optional

MODES = ("paper", "fast")
VALUE_TARGETS = ("return", "gae")


class ConfigError(ValueError):
    """A training configuration value or key is invalid; the message names the key."""


@dataclass(frozen=True)
class PPOConfig:
    """All hyper-parameters of :mod:`drl_maca.rl.trainer` (paper Algorithm 1, Table I)."""

    # ---------------------------------------------------------------- paper, Table I
    lam: float = 0.95
    """GAE lambda (Table I: lambda in line 6 = 0.95)."""
    gamma: float = 0.99
    """Discount factor (Table I: gamma in lines 6 and 20 = 0.99)."""
    t_max: int = 8000
    """Samples per iteration: collect until the batch holds *more than* t_max valid robot-steps
    (Table I: T_max in line 7 = 8000)."""
    epochs_policy: int = 20
    """Policy epochs per iteration, E_pi (Table I: E_phi in line 11 = 20; the table's
    subscript is a typo for E_pi, the policy epochs of line 11)."""
    beta_init: float = 1.0
    """Initial KL-penalty coefficient beta (Table I: beta in line 12 = 1.0)."""
    kl_target: float = 15e-4
    """KL target (Table I: KL_target in line 12 = 15e-4)."""
    xi: float = 50.0
    """Weight of the squared hinge penalty on KL above 2*KL_target (Table I: xi in line 12
    = 50.0)."""
    lr_policy: float = 5e-5
    """Adam learning rate of the policy in stage 1, lr_theta (Table I: 5e-5 first stage)."""
    lr_policy_stage2: float = 2e-5
    """Adam learning rate of the policy in stage 2, lr_theta (Table I: 2e-5 second stage)."""
    epochs_value: int = 10
    """Value-function epochs per iteration, E_V (Table I: E_V in line 19 = 10)."""
    lr_value: float = 1e-3
    """Adam learning rate of the value network, lr_phi (Table I: lr_phi in line 21 = 1e-3)."""
    beta_high: float = 2.0
    """beta grows (x alpha) when KL > beta_high * KL_target (Table I: beta_high in line 24
    = 2.0)."""
    alpha: float = 1.5
    """Multiplicative step of the beta rule (Table I: alpha in lines 24 and 27 = 1.5)."""
    beta_low: float = 0.5
    """beta shrinks (/ alpha) when KL < beta_low * KL_target (Table I: beta_low in line 26
    = 0.5)."""

    # ---------------------------------------------------------------- not in the paper
    mode: str = "paper"
    """Update algorithm: ``"paper"`` (Algorithm 1, full batch, adaptive KL penalty) or
    ``"fast"`` (minibatch PPO-clip, see module docstring). Not in the paper."""
    value_target: str = "return"
    """Regression target of the value loss: ``"return"`` = the discounted return of the paper's
    L^V (line 20), bootstrapped with V where the trajectory was cut (time-outs and the end of
    the batch); ``"gae"`` = the GAE lambda-return A + V (lower variance, what most PPO codes
    use). Not in the paper beyond line 20's formula."""
    normalize_advantages: bool = True
    """Standardise advantages over the batch (zero mean, unit std) before the policy update.
    Not in the paper; the TensorFlow PPO codes of its time (OpenAI baselines) do it.
    It makes the surrogate's scale independent of the reward scale, which is what lets the
    fixed beta / KL_target of Table I mean the same thing for every reward design."""
    minibatch_size: int = 1024
    """Fast mode: samples per Adam step (0 = the whole batch). Paper mode always steps on the
    whole batch (Algorithm 1) and ignores this. Not in the paper."""
    chunk_size: int = 512
    """Samples per forward/backward chunk when a full-batch gradient is accumulated (limits
    memory; does not change the maths). Not in the paper."""
    clip_range: float = 0.2
    """PPO-clip epsilon of fast mode (Schulman et al. 2017: 0.2). Unused in paper mode."""
    fast_kl_stop: float = 0.02
    """Fast mode: stop the policy epochs of an iteration, before the step, at the first
    minibatch whose mean KL[pi_old|pi] exceeds this (the per-update trust region of PPO-clip
    codes, e.g. SB3's target_kl). Unused in paper mode (which stops at 4 * kl_target, line 13)."""
    max_grad_norm: float = 0.0
    """Clip the global gradient norm of each Adam step to this (0 = no clipping, the paper).
    Not in the paper."""
    bf16: bool = False
    """Run the update's forward/backward under CPU bfloat16 autocast (AMX). Weights, Adam
    state, losses and the KL test stay fp32. Not in the paper; see ``drl-maca bench train``."""
    rollout_backend: str = "auto"
    """Inference backend of data collection: ``"onnx"`` (ONNX Runtime graph rebuilt from the
    current weights every iteration), ``"torch"`` (eager) or ``"auto"`` (ONNX when available).
    Not in the paper; changes only speed (means agree to 1e-5)."""
    preact_penalty: float = 0.0
    """Fast mode: weight of ``mean((pre-activation of the v and w heads)^2)`` added to the policy
    loss (0 = off, the paper). The mean of v is ``sigmoid(x) * v_max``: where full speed is
    always right (stage 1) PPO drives ``x`` to ~8, where sigmoid's slope is 3e-4, and the
    policy then cannot learn to slow down for other robots (measured on our stage-1 model:
    v = 0.78 m/s with a wall 0.5 m away all around). 1e-3 keeps ``|x|`` below ~4 and is
    negligible against the PPO gradient where the slope is healthy. Unused in paper mode.
    Not in the paper."""
    preact_margin: float = 0.0
    """Fast mode: the penalty above acts only on the part of ``|x|`` beyond this margin,
    ``preact_penalty * mean(relu(|x| - preact_margin)^2)`` (0 = the plain quadratic). With
    the plain quadratic, 3e-3 also pulls the cruise pre-activation towards 0 and capped the
    deterministic cruise speed of models/stage2 (first release) at ~0.74 m/s; a margin of 3
    leaves ``v`` free up to sigmoid(3) = 0.95 v_max and ``w`` up to tanh(3) = 0.995 w_max while
    still stopping saturation (slope of sigmoid at 3: 0.045, at 8: 3e-4). Not in the paper."""
    v_gain: float = 1.0
    """Fast mode: ``PolicyNet.v_gain``, the mean of v is ``sigmoid(x) * v_gain * v_max`` (1 = the
    paper), clipped to v_max where it is executed. With ``preact_margin`` 3 the deterministic
    cruise speed is capped at sigmoid(3) = 0.95 v_max; 1.05 lets it reach v_max at x = 3. A run
    with ``--init`` trains the model with this gain whatever gain the model was saved with.
    Not in the paper."""
    anchor_kl: float = 0.0
    """Fast mode, a run started with ``--init``: weight of ``KL[pi_init | pi]``, the KL divergence
    from the policy the run started from (kept frozen, saved in the checkpoint) to the current
    one, averaged over the minibatch and added to the policy loss (0 = off). Every run continued
    from a shipped model since session 6 lost on some scenarios within 25 iterations while it
    learnt others; the anchor keeps the policy near its start wherever the new batches give no
    consistent gain (the reference-policy KL of fine-tuning). Not in the paper."""
    shield_imitation: float = 0.0
    """Fast mode: weight of an imitation term towards the safety shield's correction
    (:func:`drl_maca.rl.shield.imitation_targets`, default ``ShieldConfig``) added to the policy
    loss, ``shield_imitation * mean(mask * ((dv / v_max)^2 + shield_imitation_turn *
    (dw / w_max)^2))`` over the minibatch, ``(dv, dw) = mean - target``, where ``mask`` marks
    the samples whose action mean the shield would slow or turn (0 = off). The robots still
    execute the policy's own sampled actions (the shield is not in the loop, so PPO stays
    on-policy and the policy cannot lean on it); the labels only tell it where the shield would
    have acted. Session 20: with ``init_std_scale`` 0.5 from the seventh release, the corridor
    and the crowded circles gained on both validation sets. Not in the paper."""
    shield_imitation_turn: float = 1.0
    """Fast mode, with ``shield_imitation``: weight of the angular component of the imitation
    term relative to the linear one (1 = both alike, the eighth release's run 2z; 0 = imitate
    only the shield's speed limit, not its turn). Session 21, from the seventh release with 2z's
    other settings (validation A): 0 kept the 100-robot circle (0.838 against 2z's 0.466) but
    lost the non-cooperative agents (0.742 against 0.975); 0.3 (the ninth release's run 2zt)
    raised the random layouts and the group swap. Not in the paper."""
    teacher_model: str = ""
    """Fast mode, with ``teacher_imitation``: directory of a trained model (``drl-maca
    ship-model`` output or a run's ``model/``; loaded from safetensors, no code runs) whose
    deterministic actions, as ``policy_node`` would execute them (its own normaliser, clipped
    to the bounds), label the rollout's samples. It must take the run's scans (beams, frames)
    from the same laser mount (``laser_offset``) and have the same action bounds. "" = none.
    Not in the paper."""
    teacher_imitation: float = 0.0
    """Fast mode: weight of an imitation term towards ``teacher_model``'s actions added to the
    policy loss, ``teacher_imitation * mean(mask * ((dv / v_max)^2 + (dw / w_max)^2))`` over the
    minibatch, ``(dv, dw) = mean - teacher's action``, where ``mask`` marks the samples of the
    robots in ``teacher_groups`` (0 = off). As with ``shield_imitation`` the robots execute the
    policy's own sampled actions (PPO stays on-policy); the teacher only labels the states the
    student visits (DAgger's labelling, inside PPO). For combining two models' skills: the
    student (``--init``) is pulled towards the teacher on the labelled groups. Session 29 (weight
    200, ``teacher_others`` the ``--init`` model): the ninth release held to itself stays at its
    level over 100 iterations; the 2-hour model taught the obstacle groups by the ninth gains
    its corridor. Not in the paper."""
    teacher_groups: str = ""
    """Fast mode, with ``teacher_imitation``: comma-separated scenario names of the run's mix
    (e.g. ``train_circle,train_circle_even``) whose robots' samples the teacher labels; "" = every
    sample. A name the mix does not hold is an error when the trainer starts. Not in the paper."""
    teacher_others: str = ""
    """Fast mode, with ``teacher_imitation`` and ``teacher_groups``: directory of a second
    teacher model that labels the samples of every group *not* in ``teacher_groups`` (same
    requirements, same weight; "" = those samples are not labelled). With the ``--init`` model
    here the student is held to its own actions on the other groups (self-distillation) while
    it learns the first teacher's on the listed ones. Not in the paper."""
    teacher_free: str = ""
    """Fast mode, with ``teacher_imitation``: comma-separated scenario names of the run's mix
    whose samples no teacher labels, ``teacher_others`` included (PPO alone learns them: a skill
    neither teacher has, while the student is held to its teachers elsewhere); "" = none. Not
    in ``teacher_groups``. Not in the paper."""
    teacher_clear_view: float = 0.0
    """Fast mode, with ``teacher_imitation`` (its weight): a range [m] (at most the laser's
    ``range_max``); a sample in whose stacked scans every beam reads at least this far (nothing
    in view) is labelled with the straight-to-goal action of
    :func:`~drl_maca.rl.teacher.clear_view_labels` instead of a teacher's, in ``teacher_free``
    groups too; with no ``teacher_model`` these are the only labels (0 = off). For the stage-2
    models' habit of leaving the line to a goal with nothing in view (session 33:
    ``models/stage2`` alone in the open, goal 8 m ahead, arcs 0.54 m to the left and back, 0.40 s
    of extra time; two runs of 100 iterations with 4.0 m took it to 0.20 m and 0.10 s, but the
    circles were not faster and validation A 0.944 against 0.951: not shipped). Not in the
    paper."""
    demo_path: str = ""
    """Fast mode, with ``demo_imitation``: demonstration files (``drl-maca demos`` output,
    :class:`~drl_maca.rl.demos.DemoSet`; comma-separated to join several), recorded with the
    run's laser (beams, frames, range, field of view, mount within ``laser_offset_jitter``) and
    action bounds. Loaded when the trainer starts and on ``--resume`` (which refuses files that
    changed since the checkpoint). "" = none. Not in the paper."""
    demo_imitation: float = 0.0
    """Fast mode: weight of an imitation term towards the demonstrations of ``demo_path`` added
    to the policy loss of every minibatch, ``demo_imitation * mean((dv / v_max)^2 + (dw /
    w_max)^2)`` over ``demo_batch`` demonstrations drawn at random, ``(dv, dw) = mean -
    demonstrated action`` (their observations normalised with the run's current normaliser).
    Unlike ``teacher_imitation`` the labelled states are the demonstrator's, not the rollout's:
    for a skill the policy does not show on its own (session 34: the privileged planner's
    passes of a block in the corridor family). 0 = off. Not in the paper."""
    conflict_bank: str = ""
    """Stage 2: conflict-bank files (``drl-maca conflicts`` output, comma-separated to join
    several) that the mix's ``train_conflicts:N`` group draws its layouts from
    (:class:`~drl_maca.sim.conflicts.ConflictGenerator`): episodes cut out a few seconds before
    a collision of the model the bank was mined with, so that PPO meets the situations where it
    fails more often than the random draws bring them. Loaded when the trainer starts and on
    ``--resume`` (which refuses files that changed since the checkpoint). "" = none (and no
    ``train_conflicts`` group). Not in the paper (session 37)."""
    demo_batch: int = 256
    """Fast mode, with ``demo_imitation``: demonstrations drawn (with replacement) for every
    minibatch's imitation term."""
    value_warmup: int = 0
    """Iterations at the start of a run (not of a ``--resume``, which continues the count)
    that update the value network only, leaving the policy untouched. For ``--init`` from a
    shipped model, which carries no value network (``ship-model`` drops it): the fresh critic's
    advantages are noise until it has fitted the returns, and PPO steps on them would undo the
    policy. 0 = off. Measured from models/stage2: 20 iterations bring the explained variance
    to ~0.45, 60 to ~0.55 (stage 2c ended at ~0.65). Not in the paper."""
    init_std_scale: float = 1.0
    """Multiply the policy's standard deviation of an ``--init`` model by this factor when the
    run starts (not on ``--resume``, which restores the run's own std; 1 = keep the model's).
    The std stays a learnt parameter afterwards. For continuing a model whose exploration
    noise hides the encounters its deterministic policy (the evaluation's) gets wrong, e.g.
    symmetric head-on encounters that action noise breaks up. The KL of a given change of the
    mean grows with 1/scale^2, so ``fast_kl_stop`` may need scaling too. Not in the paper."""
    proximity_weight: float = 0.0
    """``SimConfig.w_proximity`` of the training simulator: reward per metre of scan clearance
    below ``proximity_margin``, per step (<= 0; 0 = off, the paper's reward). Not in the paper."""
    proximity_margin: float = 0.2
    """``SimConfig.proximity_margin`` of the training simulator [m]."""
    keep_right_weight: float = 0.0
    """``SimConfig.w_keep_right`` of the training simulator: a penalty per step for driving to
    the left of the goal's bearing, ``w * (v / v_max) * min(max(a, 0), pi / 2)`` (<= 0; 0 =
    off, the paper's reward): robots that meet learn to pass on the same side. Not in the
    paper."""
    collision_reward: float = -15.0
    """``SimConfig.r_collision`` of the training simulator: the reward of a collision with a
    robot or an obstacle (the paper: r_collision = -15, Sec. IV-A; < 0). A larger penalty puts
    a higher price on the collisions at speed that end most failed episodes; the arrival
    reward stays the paper's 15. Only -15 is in the paper."""
    progress: str = "euclidean"
    """``SimConfig.progress`` of the training simulator: the distance the progress reward
    measures, ``euclidean`` (the straight line to the goal, the paper) or ``geodesic`` (the
    shortest path around the scenario's walls and obstacles, :mod:`drl_maca.sim.geodesic`:
    a robot that follows a wall towards the way round is no longer punished for it; the same
    as the straight line wherever the goal is in sight). Only ``euclidean`` is in the paper."""
    frames: int = 3
    """``SimConfig.frames`` of the training simulator: consecutive scans stacked per observation
    (the paper: 3, i.e. 0.2 s of history at 10 Hz). An ``--init`` model with fewer frames is
    widened (:func:`drl_maca.rl.network.widen_frames`: the added, older frames enter with zero
    weights, so the run starts from exactly the init model's behaviour). Only 3 is in the
    paper."""
    laser_offset: float = 0.04
    """``SimConfig.laser_offset`` of the training simulator [m]: the laser's mount ahead of the
    robot centre along its heading (default 0.04 m, the simulator's, where the fifth and sixth
    releases of models/stage2 drive). The configs of models/stage1 and of the stage-2 runs up to 2m set
    0.08 m, our first reading of the paper's "mounted on the forepart": there a neighbour 0.3 m
    to the side, shoulder to shoulder, falls on 23 of the 512 beams (45 at 0.04 m, 67 at the
    centre). Saved in the model (``laser.offset``); the evaluation simulates the laser where
    the model says it is."""
    laser_offset_jitter: float = 0.0
    """Half-width [m] of a uniform draw of the training laser's mount around ``laser_offset``,
    redrawn before every iteration's rollout (all robots of the iteration share it; 0 = fixed,
    the default). A policy that sees its neighbours from slightly different mounts cannot rely
    on the few beams at the edge of one mount's view (README, "Session 12": moving a re-projected
    scanner by 1 cm swung the evaluation corridor between 0.07 and 0.65). Must not exceed
    ``laser_offset`` (the mount stays ahead of the centre). Not in the paper."""
    scan_noise: float = 0.0
    """``SimConfig.scan_noise`` of the training simulator [m]: std of Gaussian range noise on
    every return (0 = exact, the paper). Not in the paper: training with a real scanner's
    noise. Saved in the model's config; ``drl-maca eval --scan-noise`` measures any model under
    noise."""
    scan_dropout: float = 0.0
    """``SimConfig.scan_dropout`` of the training simulator: probability that a beam reports no
    return (0 = none, the paper). Not in the paper."""
    stage2_mix: str = "paper"
    """Scenario mix of stage 2 (``drl_maca.sim.scenarios.STAGE2_MIXES``): ``paper`` = the 7
    training scenarios of Fig. 6, 58 robots; ``circles`` = those plus two evenly spaced
    circles of 10 and 20 robots (``train_circle_even``, the symmetric head-on encounter of the
    evaluation circles), 88 robots; ``circles_corridor`` = ``circles`` plus two narrow
    corridors with blocks (``train_blocked_corridor``, 6 robots each), 100 robots;
    ``circles_dense`` = the 7 plus evenly spaced circles of 20 and 30 robots, 108 robots;
    ``circles_arrival`` = ``circles`` plus two groups of 10 robots that start 0.3-1.5 m from
    their goals among obstacles (``train_arrival``: the last metre of a trip), 108 robots;
    ``circles_arrival_corridor`` = ``circles_arrival`` plus the two blocked corridors, 120
    robots; ``circles_arrival_obstacles`` = ``circles_arrival`` plus a second copy of
    ``train_wall_gap``, ``train_cluttered`` and ``train_narrow_room``, 130 robots (the others:
    ``STAGE2_MIXES``). A custom mix lists ``scenario:robots`` groups (training scenarios only)
    and mix names separated by commas (``drl_maca.sim.scenarios.stage2_mix_entries``), e.g.
    ``circles_arrival,train_wall_gap:8,train_blocked_corridor:6``. Only ``paper`` is in the
    paper."""
    respawn: bool = True
    """Re-draw each robot of the stage-1 ``random_open`` scenario on its own as soon as it ends
    (new start and goal; :class:`~drl_maca.sim.MultiRobotSim` ``respawn``), instead of waiting
    until all 20 robots of the group have ended. Keeps the robot density constant and removes
    the parked robots that otherwise pile up as obstacles. The paper does not say how episodes
    end in training; the public reimplementation resets robots individually too. Not in the
    paper."""
    curriculum_side: float = 30.0
    """Stage-1 density curriculum: side [m] of the ``random_open`` square at the start of
    training (0 = off: the scenario's own side from the first iteration). The square then
    shrinks by ``curriculum_shrink`` after every iteration whose success rate reaches
    ``curriculum_success``, down to the scenario's side (11.2 m for 20 robots). Why: in the
    dense square a fresh policy meets other robots before it has learnt to seek its goal; the
    -15 collisions then teach it to stand still (measured: mean speed 0.08 m/s, success 0 after
    200k samples), while with few encounters it learns goal seeking in ~40 iterations and the
    encounters are added as it gets better. Not in the paper (it does not give the size)."""
    curriculum_success: float = 0.6
    """Success rate of an iteration at which the stage-1 square shrinks (see
    ``curriculum_side``). Not in the paper."""
    curriculum_shrink: float = 0.97
    """Factor on the side of the stage-1 square per qualifying iteration (see
    ``curriculum_side``). Not in the paper."""
    seed: int = 0
    """Seed of everything (network init, action sampling, scenario draws). Not in the paper."""
    threads: int = 2
    """torch intra-op threads (``torch.set_num_threads``). Not in the paper."""
    checkpoint_every: int = 10
    """Save the model directory DIR/model every this many iterations (and at the end). The
    resume checkpoint DIR/checkpoint.pt is written after *every* iteration. Not in the paper."""

    # ---------------------------------------------------------------- construction
    def __post_init__(self):
        self.validate()

    def validate(self) -> "PPOConfig":
        """Raise :class:`ConfigError` naming the first invalid field."""

        def need(cond: bool, name: str, what: str):
            if not cond:
                raise ConfigError(f"{name}: {what} (got {getattr(self, name)!r})")

        for f in fields(self):
            v = getattr(self, f.name)
            want = _field_type(f)
            if want is bool:
                need(isinstance(v, bool), f.name, "must be true or false")
            elif want is int:
                need(isinstance(v, int) and not isinstance(v, bool), f.name, "must be an integer")
            elif want is float:
                need(isinstance(v, (int, float)) and not isinstance(v, bool)
                     and math.isfinite(float(v)), f.name, "must be a finite number")
            elif want is str:
                need(isinstance(v, str), f.name, "must be a string")
        need(0.0 <= self.lam <= 1.0, "lam", "must be in [0, 1]")
        need(0.0 <= self.gamma < 1.0, "gamma", "must be in [0, 1)")
        need(self.t_max >= 1, "t_max", "must be >= 1 sample")
        need(self.epochs_policy >= 0, "epochs_policy", "must be >= 0")
        need(self.epochs_value >= 0, "epochs_value", "must be >= 0")
        need(self.beta_init > 0, "beta_init", "must be > 0")
        need(self.kl_target > 0, "kl_target", "must be > 0")
        need(self.xi >= 0, "xi", "must be >= 0")
        need(self.lr_policy > 0, "lr_policy", "must be > 0")
        need(self.lr_policy_stage2 > 0, "lr_policy_stage2", "must be > 0")
        need(self.lr_value > 0, "lr_value", "must be > 0")
        need(self.alpha > 1.0, "alpha", "must be > 1 (the beta step factor)")
        need(self.beta_high > self.beta_low > 0, "beta_high", "must be > beta_low > 0")
        need(self.mode in MODES, "mode", f"must be one of {MODES}")
        need(self.value_target in VALUE_TARGETS, "value_target", f"must be one of {VALUE_TARGETS}")
        need(self.minibatch_size >= 0, "minibatch_size", "must be >= 0 (0 = full batch)")
        need(self.chunk_size >= 1, "chunk_size", "must be >= 1")
        need(0 < self.clip_range < 1, "clip_range", "must be in (0, 1)")
        need(self.fast_kl_stop > 0, "fast_kl_stop", "must be > 0")
        need(self.max_grad_norm >= 0, "max_grad_norm", "must be >= 0 (0 = off)")
        need(self.rollout_backend in ("auto", "onnx", "torch"), "rollout_backend",
             "must be one of ('auto', 'onnx', 'torch')")
        need(self.curriculum_side >= 0, "curriculum_side", "must be >= 0 m (0 = off)")
        need(0 <= self.curriculum_success <= 1, "curriculum_success", "must be in [0, 1]")
        need(0 < self.curriculum_shrink < 1, "curriculum_shrink", "must be in (0, 1)")
        need(self.preact_penalty >= 0, "preact_penalty", "must be >= 0 (0 = off)")
        need(self.preact_margin >= 0, "preact_margin",
             "must be >= 0 (0 = penalise the whole pre-activation)")
        from drl_maca.sim.conflicts import CONFLICT_GROUP, split_banks
        from drl_maca.sim.scenarios import get_generator, stage2_mix_entries

        try:  # a named mix or a custom one; the generators check the robot counts
            entries = stage2_mix_entries(self.stage2_mix)
            for name, n in entries:
                if name != CONFLICT_GROUP:  # the banks are read when the trainer starts
                    get_generator(name, n)
        except ValueError as exc:
            raise ConfigError(f"stage2_mix: {exc}") from None
        wants = any(name == CONFLICT_GROUP for name, _ in entries)
        need(not wants or bool(split_banks(self.conflict_bank)), "conflict_bank",
             f"is empty while stage2_mix has a {CONFLICT_GROUP} group: give the bank files it draws from "
             "(drl-maca conflicts --out FILE.json)")
        need(wants or not split_banks(self.conflict_bank), "conflict_bank",
             f"is set while stage2_mix has no {CONFLICT_GROUP}:N group to draw from it: add one, or conflict_bank: ''")
        try:  # the simulator's own rules (SimConfig's fields of the same names)
            self.sim_config()
        except ValueError as exc:
            raise ConfigError(f"proximity_weight / proximity_margin / keep_right_weight / collision_reward / "
                              f"progress / frames / laser_offset / scan_noise / scan_dropout: {exc}") from None
        need(math.isfinite(self.laser_offset_jitter) and 0 <= self.laser_offset_jitter <= self.laser_offset,
             "laser_offset_jitter", "must be in [0, laser_offset] m (0 = a fixed mount)")
        need(0 < self.init_std_scale <= 10, "init_std_scale", "must be in (0, 10] (1 = keep)")
        need(math.isfinite(self.anchor_kl) and self.anchor_kl >= 0, "anchor_kl", "must be >= 0 (0 = off)")
        need(math.isfinite(self.shield_imitation) and self.shield_imitation >= 0, "shield_imitation",
             "must be >= 0 (0 = off)")
        need(math.isfinite(self.shield_imitation_turn) and self.shield_imitation_turn >= 0,
             "shield_imitation_turn", "must be >= 0 (1 = the turn weighs as much as the speed)")
        need(self.shield_imitation == 0 or self.mode == "fast", "shield_imitation",
             "is a term of the fast mode's loss: set mode: fast, or shield_imitation: 0")
        need(math.isfinite(self.teacher_imitation) and self.teacher_imitation >= 0,
             "teacher_imitation", "must be >= 0 (0 = off)")
        need(self.teacher_imitation == 0 or self.mode == "fast", "teacher_imitation",
             "is a term of the fast mode's loss: set mode: fast, or teacher_imitation: 0")
        need(self.teacher_imitation == 0 or bool(self.teacher_model.strip()) or self.teacher_clear_view > 0,
             "teacher_model", "is empty: teacher_imitation > 0 needs the directory of the teacher's "
             "model (or teacher_clear_view > 0 for its labels alone)")
        need(bool(self.teacher_model.strip()) or not (self.teacher_groups.strip() or self.teacher_others.strip()
                                                        or self.teacher_free.strip()),
             "teacher_model", "is empty while teacher_groups / teacher_others / teacher_free are set: "
             "they choose the samples teacher_model labels")
        need(not self.teacher_others.strip() or bool(self.teacher_groups.strip()), "teacher_others",
             "labels the groups teacher_groups leaves out: list teacher_groups too")
        need(math.isfinite(self.teacher_clear_view) and self.teacher_clear_view >= 0,
             "teacher_clear_view", "must be a range >= 0 m (0 = off)")
        need(self.teacher_clear_view == 0 or self.teacher_imitation > 0, "teacher_clear_view",
             "labels join the teacher's term: set teacher_imitation > 0 (its weight), or teacher_clear_view: 0")
        need(self.teacher_imitation > 0 or not (self.teacher_model.strip() or self.teacher_groups.strip()
                                                or self.teacher_others.strip() or self.teacher_free.strip()),
             "teacher_imitation", "is 0 while teacher_model / teacher_groups / teacher_others / teacher_free "
             "are set: set a weight > 0 or clear them")
        for key in ("teacher_groups", "teacher_free"):
            text = getattr(self, key)
            need(all(n.strip() for n in text.split(",")) or not text.strip(),
                 key, "has an empty name: give comma-separated scenario names, e.g. "
                 "train_circle,train_circle_even")
        from drl_maca.rl.teacher import parse_groups

        both = set(parse_groups(self.teacher_groups)) & set(parse_groups(self.teacher_free))
        need(not both, "teacher_free", f"names {sorted(both)}, which teacher_groups gives to the "
             "teacher: a group is either labelled or free")
        need(math.isfinite(self.demo_imitation) and self.demo_imitation >= 0, "demo_imitation",
             "must be >= 0 (0 = off)")
        need(self.demo_imitation == 0 or self.mode == "fast", "demo_imitation",
             "is a term of the fast mode's loss: set mode: fast, or demo_imitation: 0")
        need(self.demo_imitation == 0 or bool(self.demo_path.strip()), "demo_path",
             "is empty: demo_imitation > 0 needs demonstration files (record them with `drl-maca demos`)")
        need(self.demo_imitation > 0 or not self.demo_path.strip(), "demo_imitation",
             "is 0 while demo_path is set: give the term a weight > 0, or demo_path: ''")
        need(self.demo_batch >= 1, "demo_batch", "must be >= 1 demonstrations per minibatch")
        need(self.anchor_kl == 0 or self.mode == "fast", "anchor_kl",
             "is a term of the fast mode's loss: set mode: fast, or anchor_kl: 0")
        from drl_maca.rl.network import check_v_gain

        try:  # PolicyNet's rule
            check_v_gain(self.v_gain)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        need(self.v_gain == 1 or self.mode == "fast", "v_gain",
             "changes the fast mode's policy: set mode: fast, or v_gain: 1")
        need(self.value_warmup >= 0, "value_warmup", "must be >= 0 iterations (0 = off)")
        need(self.seed >= 0, "seed", "must be >= 0")
        need(self.threads >= 1, "threads", "must be >= 1")
        need(self.checkpoint_every >= 1, "checkpoint_every", "must be >= 1 iteration")
        return self

    def sim_config(self):
        """The training simulator's ``SimConfig`` (paper constants plus this run's fields)."""
        from drl_maca.sim import SimConfig

        return SimConfig(w_proximity=self.proximity_weight, w_keep_right=self.keep_right_weight,
                         proximity_margin=self.proximity_margin, r_collision=self.collision_reward,
                         frames=self.frames, progress=self.progress,
                         laser_offset=self.laser_offset, scan_noise=self.scan_noise,
                         scan_dropout=self.scan_dropout)

    @classmethod
    def for_stage(cls, stage: int) -> "PPOConfig":
        """Table I defaults (stage 1 or 2 only differ in lr_theta, which both fields hold)."""
        if stage not in (1, 2):
            raise ConfigError(f"stage: must be 1 or 2, got {stage!r}")
        return cls()

    def policy_lr(self, stage: int) -> float:
        """lr_theta of a stage: ``lr_policy`` (stage 1) or ``lr_policy_stage2`` (stage 2)."""
        if stage not in (1, 2):
            raise ConfigError(f"stage: must be 1 or 2, got {stage!r}")
        return float(self.lr_policy if stage == 1 else self.lr_policy_stage2)

    def replace(self, **changes) -> "PPOConfig":
        """A copy with fields changed (validated; unknown names raise ConfigError)."""
        return self.with_mapping(changes, source="replace()")

    def with_mapping(self, mapping: Mapping[str, Any], source: str = "mapping") -> "PPOConfig":
        """A copy with the fields of ``mapping`` set (type-checked, ints accepted for floats)."""
        if not isinstance(mapping, Mapping):
            raise ConfigError(f"{source}: expected a mapping of field: value, got "
                              f"{type(mapping).__name__}")
        known = {f.name: f for f in fields(self)}
        changes = {}
        for key, value in mapping.items():
            if key not in known:
                close = _close_names(str(key), known)
                hint = f"; did you mean {close}?" if close else ""
                raise ConfigError(
                    f"{source}: unknown key {key!r}{hint} Valid keys: {', '.join(known)}")
            changes[key] = _coerce(known[key], value, source)
        try:
            return dataclasses.replace(self, **changes)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None

    def with_yaml(self, path: str) -> "PPOConfig":
        """A copy with the keys of a YAML file (a flat mapping ``field: value``) applied."""
        import yaml

        try:
            with open(path, encoding="utf-8") as f:
                data = yaml.safe_load(f)
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read the config file: {exc}") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML: {exc}") from None
        if data is None:
            data = {}
        return self.with_mapping(data, source=str(path))

    def with_overrides(self, items: Iterable[str]) -> "PPOConfig":
        """A copy with ``key=value`` strings applied (values parsed as YAML scalars)."""
        import yaml

        out = {}
        for item in items or ():
            key, sep, text = str(item).partition("=")
            key = key.strip()
            if not sep or not key:
                raise ConfigError(f"--set {item!r}: expected key=value, e.g. --set t_max=4000")
            try:
                value = yaml.safe_load(text) if text.strip() else ""
            except yaml.YAMLError:
                value = text
            out[key] = value
        return self.with_mapping(out, source="--set")

    def to_dict(self) -> dict:
        """Plain JSON-serialisable dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "PPOConfig":
        """Inverse of :meth:`to_dict` (unknown keys raise ConfigError)."""
        return cls().with_mapping(data, source="config dict")


def _field_type(f: dataclasses.Field):
    t = f.type
    if isinstance(t, str):
        t = {"float": float, "int": int, "bool": bool, "str": str}.get(t, t)
    return t


def _coerce(f: dataclasses.Field, value: Any, source: str):
    want = _field_type(f)
    if want is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if want is float and isinstance(value, str):
        try:  # YAML 1.1 reads "5e-5" (no dot) as a string
            return float(value)
        except ValueError:
            pass
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, float),
        str: isinstance(value, str),
    }.get(want, True)
    if not ok:
        raise ConfigError(
            f"{source}: key {f.name!r} expects a {want.__name__}, got {value!r} "
            f"({type(value).__name__})")
    return value


def _close_names(key: str, known) -> Optional[str]:
    import difflib

    m = difflib.get_close_matches(key, list(known), n=2, cutoff=0.6)
    return " or ".join(repr(x) for x in m) if m else None
