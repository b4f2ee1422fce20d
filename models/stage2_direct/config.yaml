# Fast mode, the direct recipe's step (session 27; models/stage2_direct, the 2-hour recipe, not
# the default model): 2zt's settings (the ninth release's run: 2y's mix and step, half the
# exploration noise of the --init model, the imitation term towards the safety shield's
# correction, weight 20, its turn weighted 0.3) with bf16 (a CPU with bfloat16; the Makefile's
# TRAIN_ARGS turns it off elsewhere). Run twice, each from the run before, after one
# fast_stage2_direct run from the stage-1 model (docs/experiments.md, "Session 25"-"Session 27"):
#   drl-maca train --stage 2 --init runs/stage2_direct/model --out runs/stage2_direct_s1 --config fast_stage2_direct_step --seed 70 --iterations 50
#   drl-maca train --stage 2 --init runs/stage2_direct_s1/model --out runs/stage2_direct_s2 --config fast_stage2_direct_step --seed 77 --iterations 50
# Not in the paper: the mix, the gain, the margin, the noise scale, the imitation term.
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
bf16: true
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
init_std_scale: 0.5
shield_imitation: 20.0
shield_imitation_turn: 0.3
v_gain: 1.05
