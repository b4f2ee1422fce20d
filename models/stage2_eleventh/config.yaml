# Fast mode, stage 2 "corridor": the recipe of the eleventh release (models/stage2, session 35;
# the runs Y2 / Y3 / Y4 of session 34, docs/experiments.md "Session 34" and "Session 35"): the
# tenth release (models/stage2_tenth) taught the privileged planner's corridor passes by
# recorded demonstrations, in three rounds. Each round: `drl-maca demos --policy planner:M` on
# the three corridor-family training groups (seeds of the training range), then 2zt's settings
# with the crowd mix plus `train_lane_block:4` and `train_squeeze_corridor:6`, held to the --init
# model M itself by the teacher term (teacher_model = teacher_others = M, 1000) except on the
# three corridor groups (teacher_free: PPO and the demonstrations only there), and the
# demonstrations imitated with weight 300 (the planned steps of every round so far listed
# twice, then the round-1 model's own steps around its plans, a1). fp32 (bf16: false; the runs
# were made on a CPU without bf16 hardware, where bf16 is emulated and 10x slower).
# The model and demonstration paths are those of round 1, relative to the repository root;
# `make reproduce-corridor` sets them for each round with --set (the Makefile, "reproduce-corridor").
# Not in the paper: the mix, the gain, the margin, the imitation terms, the demonstrations.
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 2
minibatch_size: 256
lr_policy: 5.0e-4
lr_policy_stage2: 1.0e-4
lr_value: 1.0e-3
clip_range: 0.2
fast_kl_stop: 0.03
max_grad_norm: 0.5
value_target: gae
normalize_advantages: true
bf16: false
lam: 0.95
gamma: 0.99
threads: 2
checkpoint_every: 10
preact_penalty: 3.0e-3
preact_margin: 3.0
stage2_mix: circles_arrival,train_wall_gap:8,train_wall_gap:8,train_blocked_corridor:6,train_blocked_corridor:6,train_swap_corridor:6,train_converge:12,train_converge:12,train_group_swap:12,train_random:15,train_lane_block:4,train_squeeze_corridor:6
value_warmup: 0
laser_offset: 0.04
anchor_kl: 0.0
init_std_scale: 1.0
shield_imitation: 20.0
shield_imitation_turn: 0.3
v_gain: 1.05
teacher_imitation: 1000.0
teacher_model: models/stage2_tenth
teacher_groups: train_converge
teacher_others: models/stage2_tenth
teacher_free: train_blocked_corridor,train_lane_block,train_squeeze_corridor
demo_path: runs/corridor_demos/r1.npz,runs/corridor_demos/a1.npz
demo_imitation: 300.0
