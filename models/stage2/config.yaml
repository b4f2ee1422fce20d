# Fast mode, stage 2 "2x" (the sixth release's run; session 15): stage 2m's settings with the
# speed gain v_gain 1.05 (the deterministic cruise was capped at sigmoid(3) = 0.95 v_max by the
# pre-activation margin) and an anchor to the policy it starts from (anchor_kl 1.0: every run
# continued from a shipped model without one lost the crowds within 25-50 iterations),
# continued from the fifth release with its value network (no warm-up) and its laser 0.04 m
# ahead of the centre (not in the paper: the mix, the gain, the anchor):
#   drl-maca train --stage 2 --init runs/shipped/stage2 --out runs/stage2x --config fast_stage2x --iterations 50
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
value_warmup: 0
laser_offset: 0.04
anchor_kl: 1.0
v_gain: 1.05
