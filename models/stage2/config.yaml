# Fast mode, stage 2 "2y" (the seventh release's run; session 18): the sixth release (2x)
# continued with its value network on the `circles_arrival` mix plus a second and third
# `train_wall_gap`, two blocked corridors and a second `train_swap_corridor` (the scenarios
# where flows merge; 142 robots), four times 2x's step (lr 1e-4, KL stop 0.03, the step of
# stage 2b) and no anchor (not in the paper: the mix, the gain, the margin):
#   drl-maca train --stage 2 --init runs/shipped/stage2x --out runs/stage2y --config fast_stage2y --iterations 50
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
bf16: false
lam: 0.95
gamma: 0.99
threads: 2
checkpoint_every: 10
preact_penalty: 3.0e-3
preact_margin: 3.0
stage2_mix: circles_arrival,train_wall_gap:8,train_wall_gap:8,train_blocked_corridor:6,train_blocked_corridor:6,train_swap_corridor:6
value_warmup: 0
laser_offset: 0.04
anchor_kl: 0.0
v_gain: 1.05
