# Fast mode, stage 2 continued ("stage 2b"), the third of the four runs of models/stage2:
#   drl-maca train --stage 2 --init runs/stage2/model --out runs/stage2b --config fast_stage2b
# Starts from the first stage-2 run (ppo_fast_stage2.yaml, 500 iterations), whose curve was
# still rising, with one change: preact_margin 3.0. The plain quadratic penalty of
# ppo_fast_stage2.yaml stopped the saturation but also held the cruise speed of the
# deterministic policy at ~0.74 m/s; with the margin only |pre-activation| > 3 is penalised
# (v free up to 0.95 v_max). Everything else as ppo_fast_stage2.yaml (see its header).
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 4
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
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
