# Fast mode, stage 2 "conflicts" (session 37, a candidate): the eleventh release (models/stage2)
# trained by PPO on episodes that start a few seconds before its own collisions. The conflict
# bank (`drl-maca conflicts --policy models/stage2 ...`, drl_maca/sim/conflicts.py) holds the
# layouts of the model's deterministic episodes on training groups 2 and 4 s before each of its
# collisions; the two `train_conflicts:15` groups draw their episodes from it. The corridor
# config's mix (the eleventh's last round) with the dense random group and the two conflict
# groups added; held to models/stage2 itself by the teacher term except on the conflict groups
# and the two crowded random / swap groups (teacher_free: PPO alone there); no demonstrations
# (the corridor groups are held to the model that learnt their passes). fp32.
# Session 37: run conf1 (`--init models/stage2 --config fast_stage2_conflicts --seed 121
# --iterations 75`, bank runs/conflicts/c1.json) validation A 0.965 / 0.958 / 0.966 at it 25 /
# 50 / 75 against the eleventh's 0.973; conf2 (four conflict groups, banks c1 + c2), conf3
# (also shield_imitation 200), conf4 (and fast_kl_stop 0.1) and conf5 (no teacher) no better:
# not shipped (docs/experiments.md, "Session 37").
# Not in the paper: the mix, the gain, the margin, the imitation terms, the conflict starts.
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
stage2_mix: circles_arrival,train_wall_gap:8,train_wall_gap:8,train_blocked_corridor:6,train_blocked_corridor:6,train_swap_corridor:6,train_converge:12,train_converge:12,train_group_swap:12,train_random:15,train_lane_block:4,train_squeeze_corridor:6,train_random_dense:15,train_conflicts:15,train_conflicts:15
value_warmup: 0
laser_offset: 0.04
anchor_kl: 0.0
init_std_scale: 1.0
shield_imitation: 20.0
shield_imitation_turn: 0.3
v_gain: 1.05
teacher_imitation: 1000.0
teacher_model: models/stage2
teacher_groups: train_converge
teacher_others: models/stage2
teacher_free: train_conflicts,train_random,train_random_dense,train_group_swap
conflict_bank: runs/conflicts/c1.json
