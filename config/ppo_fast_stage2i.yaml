# Fast mode, stage 2 with the "circles" mix and stage 2e's step, plus a proximity penalty
# ("stage 2i"; not in the paper), continued from stage 2e at iteration 350 (the third release):
#   drl-maca train --stage 2 --init runs/stage2e/snapshots/it000350 --out runs/stage2i --config fast_stage2i
# The deterministic policy's collisions in the 20-robot circle come after it slowed down and
# sped up again next to a robot at its side: -1 per metre of scan clearance under 0.3 m, per
# step (the shipped model collects ~1.8 per arrived robot in circle 20, ~0.4 in circle 12).
# The value network meets the new term: 5 iterations of value warm-up.
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 4
minibatch_size: 256
lr_policy: 5.0e-4
lr_policy_stage2: 2.5e-5
lr_value: 1.0e-3
clip_range: 0.2
fast_kl_stop: 0.0075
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
stage2_mix: circles
value_warmup: 5
proximity_weight: -1.0
proximity_margin: 0.3
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
