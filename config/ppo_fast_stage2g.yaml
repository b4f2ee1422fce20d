# Fast mode, stage 2 with the "circles" mix, stage 2e's step and half 2e's exploration noise
# ("stage 2g"), continued from stage 2e at iteration 350 (the third release):
#   drl-maca train --stage 2 --init runs/stage2e/snapshots/it000350 --out runs/stage2g --config fast_stage2g
# The deterministic policy (the evaluation's) fails in symmetric encounters that the training
# noise breaks up; with half the std (init_std_scale 0.5) the training rollouts meet more of
# them. The KL of a given change of the mean is 4x larger at half the std: fast_kl_stop 0.02
# (2e: 0.0075) keeps about the same number of steps per iteration.
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 4
minibatch_size: 256
lr_policy: 5.0e-4
lr_policy_stage2: 2.5e-5
lr_value: 1.0e-3
clip_range: 0.2
fast_kl_stop: 0.02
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
init_std_scale: 0.5
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
