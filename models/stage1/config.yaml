# Fast mode: the rollout, GAE and reward of the paper, with a PPO update that learns more per
# CPU second on 2 cores. Usage: drl-maca train --stage 1 --out runs/s1 --config fast
#   (stage 2: drl-maca train --stage 2 --init runs/s1/model --out runs/s2 --config fast)
# Differences from Table I / Algorithm 1 (each a PPOConfig field):
#  * PPO-clip objective (Schulman et al. 2017) instead of the adaptive KL penalty; the epochs
#    stop early once the mean KL[pi_old | pi] of an epoch exceeds fast_kl_stop;
#  * minibatch Adam (minibatch_size) instead of full-batch steps: ~16 Adam steps per epoch
#    instead of 1, i.e. far more optimisation per collected sample;
#  * smaller batches (t_max), 4 policy and 2 value epochs of 256-sample minibatches, larger
#    learning rates, gradient norm clipping, GAE lambda-returns as value targets, bf16 autocast
#    (AMX) for the update (256 is where bf16 minibatches become efficient on this CPU).
# Stage 1 also uses two simulator choices that are PPOConfig fields with the same values in
# every mode: per-robot respawn (respawn: true) and the density curriculum (curriculum_side).
mode: fast
t_max: 4000
epochs_policy: 4
epochs_value: 2
minibatch_size: 256
lr_policy: 5.0e-4
lr_policy_stage2: 1.0e-4
lr_value: 1.0e-3
clip_range: 0.2
fast_kl_stop: 0.05
max_grad_norm: 0.5
value_target: gae
normalize_advantages: true
bf16: true
lam: 0.95
gamma: 0.99
threads: 2
checkpoint_every: 10
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
