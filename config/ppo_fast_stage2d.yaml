# Fast mode, stage 2 with the "circles" scenario mix ("stage 2d"), continued from stage 2c:
#   drl-maca train --stage 2 --init runs/stage2c/model --out runs/stage2d --config fast_stage2d
# Stage 2c's settings (lr_theta 5e-5, per-minibatch KL stop 0.015) on 88 robots: the 7
# training scenarios plus two evenly spaced circles of 10 and 20 robots facing the centre
# (train_circle_even), the symmetric head-on encounter where the stage-2c model failed most
# (evaluation circle 12: 0.66, circle 20: 0.37). value_warmup 20 fits the critic to the new
# mix (or, from a shipped model, a fresh critic) before the policy moves.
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
stage2_mix: circles
value_warmup: 20
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
