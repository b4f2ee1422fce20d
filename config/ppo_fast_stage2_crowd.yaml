# Fast mode, stage 2 "crowd": the recipe of the tenth release (models/stage2_tenth, session 31; run
# T22 of session 30, seed 91, 50 iterations): the ninth release (models/stage2_ninth; it was
# models/stage2 until session 31, the path its student's training.config records) taught the
# 2-hour model's crowd behaviour by distillation. 2zt's settings with bf16 and the --init
# model's own noise (init_std_scale 1.0); 2zt's mix plus two converging flows of 12 robots
# (train_converge: the 2-hour model 0.94 success there, the ninth 0.64-0.70; deterministic,
# `drl-maca eval --scenario train_converge:12 --seed 7000 --repeats 30`; the ninth better or
# level on every group of 2zt's mix), an open group swap (train_group_swap 12) and a second
# random group at the evaluation's 15 robots (train_random 15); models/stage2_direct labels the
# converging flows, the ninth itself every other group (teacher_imitation 1000).
# The model paths are relative to the repository root; run from it:
#   drl-maca train --stage 2 --init models/stage2_ninth --out runs/crowd --config fast_stage2_crowd --seed 91 --iterations 50
# (`make reproduce-crowd` runs it from the models that `make reproduce` and `make
# reproduce-direct` train, passing their paths with --set.)
# Seeds 88 / 91 (runs T20 / T22): validation A 0.948 / 0.951, B 0.944 / 0.943, C 0.938 / 0.944,
# the 100-robot circle 0.950 / 0.955 (A), 0.922 / 0.946 (B), 0.938 / 0.960 (C); the ninth: A
# 0.947, B 0.951, C 0.948, the 100-robot circle 0.42 / 0.47 / 0.43 (docs/experiments.md,
# "Session 30" and "Session 31").
# Not in the paper: the mix, the gain, the margin, the noise scale, both imitation terms.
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
bf16: true
lam: 0.95
gamma: 0.99
threads: 2
checkpoint_every: 10
preact_penalty: 3.0e-3
preact_margin: 3.0
stage2_mix: circles_arrival,train_wall_gap:8,train_wall_gap:8,train_blocked_corridor:6,train_blocked_corridor:6,train_swap_corridor:6,train_converge:12,train_converge:12,train_group_swap:12,train_random:15
value_warmup: 0
laser_offset: 0.04
anchor_kl: 0.0
init_std_scale: 1.0
shield_imitation: 20.0
shield_imitation_turn: 0.3
v_gain: 1.05
teacher_imitation: 1000.0
teacher_model: models/stage2_direct
teacher_groups: train_converge
teacher_others: models/stage2_ninth
