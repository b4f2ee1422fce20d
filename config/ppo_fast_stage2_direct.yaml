# Fast mode, stage 2 "direct" (session 25; an experiment towards the 2-hour training aim, not
# a release): one stage-2 run straight from the shipped stage-1 model instead of the nine-run
# chain 2 -> 2zt, with the settings that chain ended with in 2y: 2y's mix (the circles, the
# arrival groups and the merge scenarios, 142 robots), 2y's step (lr 1e-4, KL stop 0.03), the
# pre-activation margin and its penalty, the speed gain, the laser 0.04 m ahead; a critic
# warm-up (the shipped stage-1 model has no value network) and bf16 (a CPU with bfloat16).
# Session 25's run H3 (seed 69, 1,481 iterations, 5,990 s): validation A 0.81-0.88 over its
# snapshots, the 100-robot circle 0.77-0.86 (docs/experiments.md, "Session 25"); session 26's
# H7 (seed 73, 1,200 iterations, 4,888 s): 0.82 at 1,200, 0.87-0.88 after 2zt's step. With 2zt's
# imitation term from the start (shield_imitation 20, turn 0.3; run H2) the crossing and the
# corridors turned into waits (timeouts) within 130 iterations. Not in the paper: the mix, the
# gain, the margin:
#   drl-maca train --stage 2 --init models/stage1 --out runs/stage2_direct --config fast_stage2_direct --seed 69 --iterations 1481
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
stage2_mix: circles_arrival,train_wall_gap:8,train_wall_gap:8,train_blocked_corridor:6,train_blocked_corridor:6,train_swap_corridor:6
value_warmup: 20
laser_offset: 0.04
anchor_kl: 0.0
v_gain: 1.05
