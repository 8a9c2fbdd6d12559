# FIRE on PickAndPlaceXY-v0 with the simulated human, the paper's settings (FIRE.md).
#   lerobot-fire-run --config_path=configs/pick_and_place_xy.yaml [--a.b=c overrides]
env:
  task: PickAndPlaceXY-v0
demos:
  num_episodes: 15          # initial expert demonstrations (paper)
  expert:
    noise: 1.0              # human-like imperfection of the scripted demonstrator
policy:
  actor_hidden_dims: [256, 256]
  discriminator_hidden_dims: [256, 256]
  gradient_penalty_coef: 10.0
  threshold: 0.5
  beta: 20
  delta_fp: 1
  delta_fn: 3
loop:
  warmup_policy_pairs: 10000
  reclone_every: 500        # d
trainer:
  batch_size: 256
  policy_lr: 0.0001
  clone_lr: 0.001
human:
  type: simulated
  simulated:
    notice_every: 10
    reaction_delay: 0
    answer_error_rate: 0.0
budget:
  env_steps: 30000
checkpoint_fractions: [0.2, 0.5, 0.7]
eval_episodes: 100
seed: 0
