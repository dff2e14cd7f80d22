# rl-zoo3 hyperparameters of ROSAC (paper Algorithm 2), one entry per env.
# The values are the library's defaults for each env (robust_options.algos.registry): on Rooms the
# stability study's (docs/rosac.md, Stability), on F1/10th the paper's (Appendix "Experimental
# Details"; the authors' repository keyshor/rosac, test/f110_turn/masac.py). Rooms' learning rate is
# ROSAC's default schedule (1e-2 decayed linearly to 1e-3 over the first half of the run), which
# rl-zoo3's yaml cannot write (its schedules are "lin_<x>", to 0): it is left out, so ROSAC applies
# it. n_timesteps is the reproduction's budget (experiments/specs/*.toml: 350k on Rooms, the range of
# the paper's Figure 3; 1M on F1/10th). batch_size is per subtask. learning_starts is in env steps:
# a run of fewer steps never updates (the launcher warns).
RobustRooms-v0:
  n_timesteps: 350000
  policy: MultiTaskPolicy
  ent_coef: 0.05
  batch_size: 256
  learning_starts: 10000
  subtask_timeouts: pessimistic
  policy_kwargs:
    net_arch: [64, 64]
    critic_layer_norm: true
    target_actor: true
    deterministic_target_actor: true

RobustF110-v0:
  n_timesteps: 1000000
  policy: MultiTaskPolicy
  learning_rate: 0.001
  ent_coef: 0.06
  batch_size: 128
  learning_starts: 10000
  policy_kwargs:
    net_arch: [128, 128]
