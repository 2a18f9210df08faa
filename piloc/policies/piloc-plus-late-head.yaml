name: piloc
description: pheromone + local communication
world:
  n_agents: 2
  n_targets: 6
  map_size: 60
  view_radius: 5.0
  comm_range: 10.0
  pheromone_max: 10.0
  pheromone_decay: 0.02
  pheromone_window: 0
  time_mark_max: 0.3
  time_mark_rate: 0.0012
  max_steps: 250
  history_length: 10
  pheromone_observation: true
  backend: cpu
maps:
  source: dungeon
  train_split: train
  eval_split: test
  path: ''
  count: 256
  seed: 0
  long_map_share: 0.0
  long_map_fraction: 0.2
comm:
  name: range
  params:
    comm_range: -1.0
rewards:
  exploration:
    name: exploration
    weight: 1.0
    params:
      per_cell: 0.5
  reexploration:
    name: reexploration
    weight: 1.0
    params:
      scale: 0.01
      offset: -1.0
      found_value: 0.1
  collision:
    name: collision
    weight: 1.0
    params:
      penalty: 3.0
  pheromone:
    name: pheromone
    weight: 1.0
    params:
      alpha: 0.1
      beta: 0.1
  target_found:
    name: target_found
    weight: 1.0
    params:
      bonus: 0.0
fallback:
  name: none
  params: {}
train:
  total_env_steps: 100000000
  time_limit_minutes: 4.0
  num_envs: 64
  rollout_length: 32
  lr: 0.005
  critic_lr: 0.0005
  adam_eps: 1.0e-05
  anneal_lr: false
  epochs: 1
  minibatches: 16
  max_grad_norm: 0.5
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_clip: 0.2
  entropy_coef: 0.01
  value_coef: 1.0
  normalize_advantages: true
  value_norm: true
  value_norm_beta: 0.995
  curriculum: false
  curriculum_start: 10
  curriculum_increment: 10
  curriculum_max: 260
  curriculum_patience: 200
  curriculum_reset_best: false
  stop_at_curriculum_end: false
  failure_replay: 0.0
  failure_replay_times: 3
  failure_replay_capacity: 256
  imitation_weight: 1.0
  imitation_after: 75
  imitation_from_update: 0
  imitation_teaches: policy
  imitation_replaces_ppo: true
  init_from: piloc/policies/piloc.pt
  trainable: late-head
  network:
    model: egocentric
    action_mask: true
    critic_input: state
    critic_scalars: true
    paper:
      patch: 4
      conv_channels:
      - 32
      mixed_channels: 32
      mixed_positions: 16
      pheromone_channels:
      - 16
      - 16
      pheromone_positions: 8
      hidden: 128
    egocentric:
      local_radius: 10
      local_channels:
      - 16
      - 32
      - 32
      local_strides:
      - 2
      - 2
      - 1
      coarse_block: 4
      coarse_window: 31
      coarse_channels:
      - 16
      - 32
      - 32
      coarse_strides:
      - 2
      - 2
      - 2
      features: 128
      hidden: 256
      plan_hint: true
      plan_hint_bias: 2.0
      plan_hint_source: frontier-goal
      plan_hint_from: 75
      plan_hint_fresh: true
      plan_hint_flag: true
      plan_hint_late_head: true
      plan_hint_frontier_only: true
      frontier_channel: true
  algo: mappo
  offpolicy:
    replay_capacity: 1024
    batch_size: 256
    gradient_steps: 16
    learning_starts: 64
    n_step: 1
    target_update: polyak
    tau: 0.005
    target_update_every: 200
    max_grad_norm: 10.0
  qmix:
    mixing_embed: 32
    state_block: 4
    epsilon_start: 1.0
    epsilon_end: 0.05
    epsilon_env_steps: 100000
    double_q: true
  masac:
    alpha_init: 0.1
    autotune_alpha: true
    target_entropy_ratio: 0.5
    alpha_lr: 0.0003
  seed: 1
  precision: auto
  device: cpu
  validate_every: 40
  validation_scenarios: 128
  validation_seed: 1000
  torch_threads: 1
  checkpoint_every: 10
  log_every: 1
  progress: false
eval:
  scenarios: 250
  seed: 0
  n_agents: 2
  n_targets: 6
  max_steps: 250
  split: test
  fallback: null
  batch_size: null
  confidence: 0.95
  bootstrap_samples: 2000
  bootstrap_seed: 0
  deterministic: false
  device: cpu
  threads: null
plugins:
  comm:
    name: range
    plugin: piloc-comm
    distribution: piloc
    version: 0.1.0
  fallback:
    name: none
    plugin: piloc-fallback
    distribution: piloc
    version: 0.1.0
  rewards:
    exploration:
      name: exploration
      plugin: piloc-rewards
      distribution: piloc
      version: 0.1.0
    reexploration:
      name: reexploration
      plugin: piloc-rewards
      distribution: piloc
      version: 0.1.0
    collision:
      name: collision
      plugin: piloc-rewards
      distribution: piloc
      version: 0.1.0
    pheromone:
      name: pheromone
      plugin: piloc-rewards
      distribution: piloc
      version: 0.1.0
    target_found:
      name: target_found
      plugin: piloc-rewards
      distribution: piloc
      version: 0.1.0
