# rl-zoo3 hyperparameters of NAIVE (the paper's baseline: per-subtask SAC, hand-chosen start states), one entry per env.
# The values are the library's paper settings (robust_options.envs.registry: paper, Appendix
# "Experimental Details"; the authors' repository keyshor/rosac); n_timesteps is the reproduction's
# budget (experiments/specs/*.toml: 350k on Rooms, the range of the paper's Figure 3; 1M on F1/10th)
# and backend the one the figure runs use.
# batch_size is per subtask.
RobustRooms-v0:
  n_timesteps: 350000
  policy: MultiTaskPolicy
  backend: sequential
  learning_rate: 0.01
  ent_coef: 0.05
  batch_size: 100
  policy_kwargs:
    net_arch: [64, 64]

RobustF110-v0:
  n_timesteps: 1000000
  policy: MultiTaskPolicy
  backend: sequential
  learning_rate: 0.001
  ent_coef: 0.06
  batch_size: 128
  policy_kwargs:
    net_arch: [128, 128]
