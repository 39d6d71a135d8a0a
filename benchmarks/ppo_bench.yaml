# train.py --config for timing runs (docs/ppo.md, Threads): agents/configs/ppo.yaml's PPO settings, 5 held-out
# tasks evaluated never (freq beyond any run), checkpoints every 10,000 steps for their times.
ppo:
  learning_rate:
    initial: 0.0005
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
  net_arch:
  - 128
  - 128
  activation: tanh
env:
  split: train
  num_tasks: 8192
eval:
  split: test
  n_tasks: 5
  freq: 1000000
checkpoint:
  freq: 10000
search:
  n_steps: 64
  batch_size: 32
  n_epochs: 4
  learning_rate: 0.0003
  objective_weight: 1.0
