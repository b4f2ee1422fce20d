# Fast mode, stage 2 with the "circles_dense_arrival" mix ("stage 2o"; the mix is not in the
# paper), continued from the shipped fourth release (models/stage2 = stage 2m, with its critic):
#   cp -r models/stage2 runs/stage2m_shipped
#   drl-maca train --stage 2 --init runs/stage2m_shipped --out runs/stage2o --config fast_stage2o
# The fourth release ends the orbits around the goal but loses the 100-robot circle (0.09 on
# the results seed, every failure a robot-robot collision in the crowd at the centre; the third
# release: 0.49); this mix swaps the 10-robot even circle of circles_arrival for a 30-robot one
# (a denser crowd than any evaluation circle up to 20, still far from 100) and keeps the two
# train_arrival groups. Otherwise stage 2m's settings; the critic is kept, so no warm-up.
# Tried in session 10 (seed 15, 150 iterations), not shipped: the 100-robot circle fell further
# (0.06 / 0.03 / 0.05 at it. 50 / 100 / 150 on validation seeds; see README "Session 10").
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
stage2_mix: circles_dense_arrival
value_warmup: 0
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
