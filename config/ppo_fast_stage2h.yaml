# Fast mode, stage 2 with the "circles_dense" mix (the 7 scenarios plus evenly spaced circles of
# 20 and 30 robots) and stage 2e's step ("stage 2h"), continued from stage 2e at iteration 350
# (the third release):
#   drl-maca train --stage 2 --init runs/stage2e/snapshots/it000350 --out runs/stage2h --config fast_stage2h
# The third release's circle failures are robot-robot collisions in the crowd at the centre,
# mostly with a robot at the side (45-90 deg) or outside the 180 deg scan. The 30-robot circle
# (6.7-8.7 m) puts more robots in the centre than any evaluation circle up to 20; value_warmup 10
# lets the critic see it first.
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
stage2_mix: circles_dense
value_warmup: 10
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
