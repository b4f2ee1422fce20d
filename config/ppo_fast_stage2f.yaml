# Fast mode, stage 2 with the "circles" mix and half stage 2e's step ("stage 2f"), continued
# from stage 2e at iteration 350 (the third release):
#   drl-maca train --stage 2 --init runs/stage2e/snapshots/it000350 --out runs/stage2f --config fast_stage2f
# Stage 2e's training success stayed at ~0.85 from iteration 50 to 500 at lr_theta 2.5e-5;
# halving lr_theta and the KL stop once more (1.25e-5, 0.005), as 2c and 2e did.
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 4
minibatch_size: 256
lr_policy: 5.0e-4
lr_policy_stage2: 1.25e-5
lr_value: 1.0e-3
clip_range: 0.2
fast_kl_stop: 0.005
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
