# Fast mode, stage 2 "2zt" (the ninth release's run; session 21): 2z's recipe (the seventh
# release, 2y at iteration 50, continued with its value network on 2y's mix and step, half its
# exploration noise, the imitation term towards the safety shield's correction, weight 20)
# with the turn of the shield's correction weighted 0.3 against its speed limit
# (shield_imitation_turn 0.3; 2z weighs both alike). A sibling of 2z, not its continuation.
# Not in the paper: the mix, the gain, the margin, the noise scale, the imitation term:
#   drl-maca train --stage 2 --init runs/shipped/stage2y --out runs/stage2zt --config fast_stage2zt --seed 48 --iterations 50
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
init_std_scale: 0.5
shield_imitation: 20.0
shield_imitation_turn: 0.3
v_gain: 1.05
