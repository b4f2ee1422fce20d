# Fast mode, stage 2 "yield" (session 36, a candidate): the eleventh release (models/stage2)
# taught the plans of the privileged conflict planner (`drl-maca demos --policy yield:DIR`,
# drl_maca.eval.planner.YieldPlanner: stand, slow down or turn harder for a while where a
# look-ahead on copies of the simulator shows a collision) in the crowded groups. The corridor
# config's settings with the dense random group (train_random_dense:15, random_eval's density,
# new layouts every episode) added to the mix; held to models/stage2 itself by the teacher term
# except on the three crowded groups (teacher_free: PPO and the demonstrations only there); the
# demonstrations imitated with weight 300: the conflict planner's planned steps in those groups
# (y2: 100 episodes each, seed 26000) and the corridor recipe's planned steps (r1..r3), so the
# corridor passes stay taught. fp32. Not in the paper: the mix, the gain, the margin, the
# imitation terms, the demonstrations.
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
stage2_mix: circles_arrival,train_wall_gap:8,train_wall_gap:8,train_blocked_corridor:6,train_blocked_corridor:6,train_swap_corridor:6,train_converge:12,train_converge:12,train_group_swap:12,train_random:15,train_lane_block:4,train_squeeze_corridor:6,train_random_dense:15
value_warmup: 0
laser_offset: 0.04
anchor_kl: 0.0
init_std_scale: 1.0
shield_imitation: 20.0
shield_imitation_turn: 0.3
v_gain: 1.05
teacher_imitation: 1000.0
teacher_model: models/stage2
teacher_groups: train_converge
teacher_others: models/stage2
teacher_free: train_random,train_random_dense,train_group_swap
demo_path: runs/yield_demos/y2.npz,runs/corridor_demos/r1.npz,runs/corridor_demos/r2.npz,runs/corridor_demos/r3.npz
demo_imitation: 300.0
