config:
  pretrain:
    source: suite-generators
    tasks: 8192
    epochs: 6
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
    net_arch:
    - 128
    - 128
    activation: tanh
    features: flatten
    features_dim: 64
  env:
    objective_weight: 1.0
  eval:
    split: train
    first: 8192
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
args:
  env: moirs/Design-v1
  timesteps: 30000
  seed: 2
  seeds: null
  backend: null
  n_envs: 1
  force_workers: false
  out: /work/wt-bc-runs/bc-s2
  config: agents/configs/ppo_v1_bc.yaml
  resume: null
  trust_model: false
  overwrite: false
command: python train.py --env moirs/Design-v1 --config agents/configs/ppo_v1_bc.yaml
  --timesteps 30000 --seed 2 --n-envs 1 --out /work/wt-bc-runs/bc-s2
versions:
  python: 3.11.7
  numpy: 2.4.6
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  stable_baselines3: 2.9.2
  sb3_contrib: 2.9.2
  moirs_gym: 0.1.0
started_at_timesteps: 0
pretrain:
  tasks: 8192
  steps: 32727
  skipped: 0
  skipped_tasks: []
timesteps: 30208
seconds: 537.2
