# Fast mode, stage 2 with the "circles_arrival" mix and stage 2e's step ("stage 2m"; the mix is
# not in the paper), continued from the shipped third release (models/stage2, no value
# network: 30 iterations fit a fresh critic first):
#   cp -r models/stage2 runs/stage2e_shipped
#   drl-maca train --stage 2 --init runs/stage2e_shipped --out runs/stage2m --config fast_stage2m
# Every timeout of the deterministic models/stage2 on validation A (20 of its 202 failures, all
# in the random layouts) is a robot circling its goal at 0.15-0.4 m, turning at the full
# 1 rad/s without stopping; two groups of 10 robots that start 0.3-1.5 m from their goals
# (train_arrival) make that last metre frequent in training. bf16 off (this CPU has no AMX)
# and 2 value epochs as in 2k / 2l.
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 2
minibatch_size: 256
lr_policy: 5.0e-4
lr_policy_stage2: 2.5e-5
lr_value: 1.0e-3
clip_range: 0.2
fast_kl_stop: 0.0075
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
stage2_mix: circles_arrival
value_warmup: 30
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
