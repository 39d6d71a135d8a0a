# MaskablePPO on moirs/Design-v0 (train.py) and the per-task search (agents/ppo.py run_search).
# Design-v1 (the adaptation benchmark) has its own recipes: ppo_v1.yaml (PPO only) and ppo_v1_bc.yaml (shipped:
# behaviour cloning on the suite's generating designs, then PPO).
# Episodes are 2-7 steps with one terminal reward, so gamma = 1 (no discounting of the only reward)
# and a short GAE horizon; rollouts of 256 steps x n_envs hold ~100 episodes per env; ent_coef keeps
# the policy exploring the (masked) 201-action table instead of collapsing on one design early.
ppo:                      # keyword arguments of sb3_contrib.MaskablePPO
  learning_rate:          # linear decay over the run's --timesteps (a number: constant)
    initial: 0.0005
    final: 0.0
  n_steps: 256            # per env
  batch_size: 128
  n_epochs: 5
  gamma: 1.0
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
policy:
  net_arch: [128, 128]    # the MultiInputPolicy concatenates the Dict observation (2716 values)
  activation: tanh
env:                      # keyword arguments of gym.make(env_id, ...) for training
  split: train
  num_tasks: 8192         # a pool of training tasks: each generated on first draw (~0.04 s), then cached per process
eval:                     # held-out evaluation during training: one deterministic episode per test task
  split: test
  n_tasks: 100
  freq: 10000             # total env steps between evaluations
checkpoint:
  freq: 20000             # total env steps between checkpoints
search:                   # overrides for the short per-task search (run_search), also when warm-started
  n_steps: 64
  batch_size: 32
  n_epochs: 4
  learning_rate: 0.0003
  objective_weight: 1.0    # reward + 1.0 * ln(46.8 Nm / objective) for a feasible design (moirs_gym.agents.ppo.ArchiveEnv)
