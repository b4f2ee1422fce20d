# Fast mode, stage 2 annealed ("stage 2c"), the last of the four runs of models/stage2:
#   drl-maca train --stage 2 --init runs/stage2b/model --out runs/stage2c --config fast_stage2c
# Starts from stage 2b (ppo_fast_stage2b.yaml, 801 iterations), whose training success had
# stayed at ~0.70 for its last 400 iterations while the deterministic policy's results moved
# from one checkpoint to the next; the same settings with half the step: lr_theta 5e-5 and a
# per-minibatch KL stop of 0.015 (stage 2b: 1e-4, 0.03).
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 4
minibatch_size: 256
lr_policy: 5.0e-4
lr_policy_stage2: 5.0e-5
lr_value: 1.0e-3
clip_range: 0.2
fast_kl_stop: 0.015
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
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
