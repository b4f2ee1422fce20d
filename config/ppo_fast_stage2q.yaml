# Fast mode, stage 2 with the "circles_arrival_converge" mix ("stage 2q"; the mix is not in the
# paper), continued from the shipped fourth release (models/stage2 = stage 2m, with its critic):
#   cp -r models/stage2 runs/stage2m_shipped
#   drl-maca train --stage 2 --init runs/stage2m_shipped --out runs/stage2q --config fast_stage2q
# The fourth release drives straight at the centre of the 100-robot circle until its robots
# collide side by side ~4 m from it (0.09 success on the results seed; the third release
# turned aside from the start and reached 0.49). Two converging flows of 12 robots
# (train_converge: side by side on an arc of a 6-10 m circle, 0.6-0.8 m apart, every path
# through the centre) put that closing side gap into training. Otherwise stage 2m's settings;
# the critic is kept, so no warm-up.
# Tried in session 10 (seed 17, stopped at 138), not shipped: the 100-robot circle stayed at
# 0.07-0.11 on validation seeds (see README "Session 10").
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
stage2_mix: circles_arrival_converge
value_warmup: 0
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
