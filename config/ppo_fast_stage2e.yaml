# Fast mode, stage 2 with the "circles" mix and half stage 2d's step ("stage 2e"), continued
# from stage 2d at iteration 450:
#   drl-maca train --stage 2 --init runs/stage2d/model --out runs/stage2e --config fast_stage2e
# Stage 2d's training success rose from ~0.78 to ~0.85 in 450 iterations and then fell
# (0.73 at 600, the value loss doubling); halving lr_theta and the KL stop again (2.5e-5,
# 0.0075), as stage 2c did for 2b. Stage 2d's model carries its value network: no warm-up.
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
value_warmup: 0
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
