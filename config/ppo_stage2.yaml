# PPO hyper-parameters of stage 2 in paper mode: Table I of Long et al. (ICRA 2018), Algorithm 1.
# Usage: drl-maca train --stage 2 --init runs/stage1/model --out runs/stage2 --config stage2
# Every key is a field of drl_maca.rl.config.PPOConfig (see its docstrings); unknown keys are
# rejected. Stage 2 uses lr_policy_stage2 (2e-5); everything else is as in stage 1.
mode: paper            # Algorithm 1: full-batch Adam, adaptive KL penalty, early stop
lam: 0.95              # Table I: lambda (line 6)
gamma: 0.99            # Table I: gamma (lines 6, 20)
t_max: 8000            # Table I: T_max (line 7), samples per iteration
epochs_policy: 20      # Table I: E_pi (line 11)
beta_init: 1.0         # Table I: beta (line 12)
kl_target: 1.5e-3      # Table I: KL_target (line 12)
xi: 50.0               # Table I: xi (line 12)
lr_policy: 5.0e-5      # Table I: lr_theta, first stage (line 16)
lr_policy_stage2: 2.0e-5  # Table I: lr_theta, second stage
epochs_value: 10       # Table I: E_V (line 19)
lr_value: 1.0e-3       # Table I: lr_phi (line 21)
beta_high: 2.0         # Table I: beta_high (line 24)
alpha: 1.5             # Table I: alpha (lines 24, 27)
beta_low: 0.5          # Table I: beta_low (line 26)
# Not in the paper (implementation choices, see PPOConfig):
value_target: return   # L^V regresses the discounted return (line 20), bootstrapped where cut
normalize_advantages: true
max_grad_norm: 0.0     # no gradient clipping
bf16: false            # fp32 update (bf16 autocast is ~1.5x faster here, see bench train)
threads: 2
checkpoint_every: 10
