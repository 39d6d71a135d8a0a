# Behaviour cloning, then MaskablePPO, on moirs/Design-v1 (train.py --env moirs/Design-v1 --config
# agents/configs/ppo_v1_bc.yaml): ppo_v1.yaml's recipe with a pretrain step first. Before PPO the policy
# is fit by masked cross-entropy to the generating designs of the suite's 8192 training cells (each cell
# was built around that arm, so it is feasible there: agents/imitation.py); PPO then fine-tunes it with
# the light_arm reward at a smaller learning rate. docs/ppo.md has the measurements behind the values.
pretrain:
  source: suite-generators  # the generating design stored with every task of the suite's training pool
  tasks: 8192
  epochs: 6                 # validation log-likelihood of the expert actions is best at 5-10 epochs
  batch_size: 256
  learning_rate: 0.001
ppo:
  learning_rate:
    initial: 0.0002
    final: 0.0
  n_steps: 256
  batch_size: 128
  n_epochs: 5
  gamma: 1.0
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
policy:
  net_arch: [128, 128]
  activation: tanh
  features: flatten
  features_dim: 64
env:
  objective_weight: 1.0
eval:
  split: train
  first: 8192             # validation: train-split tasks 8192.. (outside the suite's 8192-task pool)
  n_tasks: 100
  freq: 5000
checkpoint:
  freq: 5000
search:
  n_steps: 64
  batch_size: 32
  n_epochs: 4
  learning_rate: 0.0003
  objective_weight: 1.0
