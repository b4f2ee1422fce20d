# Fast mode for stage 2 (58 robots, the 7 training scenarios), the second of the four runs of models/stage2:
#   drl-maca train --stage 2 --init runs/stage1/model --out runs/stage2 --config fast_stage2
# Same as ppo_fast.yaml (see its header for every difference from Table I) except:
#  * t_max 8000 (Table I's value): 58 robots give ~140 simulator steps per batch;
#  * 4 value epochs (stage 1's value fit stayed at explained variance ~0.45 with 2);
#  * a tighter per-minibatch KL stop (0.03) with lr_theta 1e-4: smaller, steadier steps when
#    fine-tuning a policy that already drives;
#  * preact_penalty 3e-3: stage 1 leaves the sigmoid of v saturated (pre-activation ~8, slope
#    3e-4), so without it stage 2 cannot teach the policy to slow down near other robots
#    (measured: success 0.42 after 220 iterations, mean v 0.78 m/s facing a wall at 0.5 m).
mode: fast
t_max: 8000
epochs_policy: 4
epochs_value: 4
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
laser_offset: 0.08       # the laser 0.08 m ahead of the centre, as this run was trained (the default is now 0.04)
