# rl-zoo3 hyperparameters of the SAC baseline on robust-options' envs: Stable-Baselines3's SAC with
# one network for all subtasks (MultiInputPolicy: the observation and the subtask's one-hot), the
# settings of the library's "sac" registry entry (robust_options.algos.registry: ROSAC's paper
# values with ROSAC's total batch, K subtasks x the per-subtask batch). The launcher uses this file
# for --algo sac on these envs only; rl-zoo3's own sac.yml serves every other env.
RobustRooms-v0:
  n_timesteps: 350000
  policy: MultiInputPolicy
  learning_rate: 0.01
  ent_coef: 0.05
  batch_size: 300
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  policy_kwargs:
    net_arch: [64, 64]

RobustF110-v0:
  n_timesteps: 1000000
  policy: MultiInputPolicy
  learning_rate: 0.001
  ent_coef: 0.06
  batch_size: 640
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  policy_kwargs:
    net_arch: [128, 128]
