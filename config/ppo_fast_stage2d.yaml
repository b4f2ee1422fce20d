# Fast mode, stage 2 annealed again ("stage 2d"), the last of the five runs of models/stage2:
#   drl-maca ship-model runs/stage2c runs/stage2c_shipped   (or: cp -r models/stage2 ...)
#   drl-maca train --stage 2 --init runs/stage2c_shipped --out runs/stage2d --config fast_stage2d
# Starts from the shipped copy of stage 2c's model, which has no value network: value_warmup
# 60 fits a fresh critic for 60 iterations before the policy moves. Then 2c's settings with
# half the step again: lr_theta 2.5e-5, per-minibatch KL stop 0.0075 (2c: 5e-5, 0.015).
# Continuing with 2c's own step instead (--config fast_stage2c --set value_warmup=20, 717
# iterations) kept the training success at ~0.78 while the deterministic policy's validation
# success swung between 0.63 and 0.75 from one 100-iteration checkpoint to the next, never
# above 2c's 0.75.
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
value_warmup: 60
