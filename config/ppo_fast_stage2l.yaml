# Fast mode, stage 2 with a longer memory and stage 2e's step ("stage 2l"; not in the paper),
# continued from the shipped third release (models/stage2, no value network) widened to 10
# frames like stage 2k, with stage 2k's critic (its model at iteration 171, trained on the
# widened policy's data) instead of a fresh one:
#   drl-maca train --stage 2 --init runs/stage2e_shipped --init-value runs/stage2k_critic \
#     --out runs/stage2l --config fast_stage2l
# Stage 2k (stage 2d's step, a fresh critic) fell from 0.876 to 0.79-0.80 on validation A in
# its first 150 iterations, the critic's explained variance ~0.45 when the policy began to
# move; here the critic starts warm (5 iterations of warm-up for the policy's own data) and
# the step is 2e's (lr_theta 2.5e-5, KL stop 0.0075). bf16 off and 2 value epochs as in 2k.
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
stage2_mix: circles
value_warmup: 5
frames: 10
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
