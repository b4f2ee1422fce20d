# Fast mode, stage 2 continued ("stage 2d"), the last of the five runs of models/stage2:
#   drl-maca ship-model runs/stage2c runs/stage2c_shipped   (or: cp -r models/stage2 ...)
#   drl-maca train --stage 2 --init runs/stage2c_shipped --out runs/stage2d --config fast_stage2d
# Stage 2c's training success was still rising (~0.78) when it stopped at 600 iterations; this
# run goes on with 2c's settings (ppo_fast_stage2c.yaml) from the shipped copy of its model,
# which has no value network: value_warmup 20 fits a fresh critic for 20 iterations before the
# policy moves.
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
value_warmup: 20
