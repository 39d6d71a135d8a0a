config:
  ppo:
    learning_rate: 0.0005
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
    num_tasks: 1024
  eval:
    split: test
    n_tasks: 50
    freq: 5000
  checkpoint:
    freq: 5000
  search:
    n_steps: 64
    batch_size: 32
    n_epochs: 4
    learning_rate: 0.0003
args:
  env: moirs/Design-v0
  timesteps: 300000
  seed: 0
  n_envs: 2
  out: runs/ppo-design-v0-300k
  config: /work/main/agents/configs/ppo.yaml
  resume: runs/ppo-design-v0-long/model.zip
command: python train.py --env moirs/Design-v0 --timesteps 300000 --seed 0 --n-envs
  2 --out runs/ppo-design-v0-300k --resume runs/ppo-design-v0-long/model.zip
versions:
  python: 3.11.7
  numpy: 2.4.6
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  stable_baselines3: 2.9.2
  sb3_contrib: 2.9.2
  moirs_gym: dev
started_at_timesteps: 160352
timesteps: 300128
seconds: 434.4
