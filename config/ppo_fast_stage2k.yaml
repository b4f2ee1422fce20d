# Fast mode, stage 2 with a longer memory ("stage 2k"; not in the paper), continued from the
# shipped third release (models/stage2 = stage 2e at iteration 350, no value network):
#   cp -r models/stage2 runs/stage2e_shipped
#   drl-maca train --stage 2 --init runs/stage2e_shipped --out runs/stage2k --config fast_stage2k
# The third release's circle-20 collisions hit robots at its side or outside the 180-degree scan
# after it had slowed down for them: 3 stacked scans (0.2 s) are its only memory. frames 10
# stacks 1 s of scans; the init model is widened (the 7 older frames enter with zero weights,
# so the run starts from exactly its behaviour) and stage 2d's step (lr_theta 5e-5, KL stop
# 0.015) lets it learn to use them. The critic is new (40 iterations of value warm-up).
# Trained on a 2-core Xeon without AMX (AVX-512 only), where bf16 autocast is slower than fp32
# (256-sample minibatch of the 10-frame critic: 112 vs 88 ms): bf16 off, and 2 value epochs
# instead of 4 (they were most of the update time).
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 2
minibatch_size: 256
lr_policy: 5.0e-4
lr_policy_stage2: 5.0e-5
lr_value: 1.0e-3
clip_range: 0.2
fast_kl_stop: 0.015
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
value_warmup: 40
frames: 10
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
