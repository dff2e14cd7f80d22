"""The run layer's parts, behind :mod:`robust_options.runs` (its public face, :func:`~robust_options.runs.train_run`).

- :mod:`~robust_options._runs.errors`: the refusals, each naming its ``field``;
- :mod:`~robust_options._runs.config`: :class:`~robust_options.runs.RunConfig` and the names it is given in;
- :mod:`~robust_options._runs.folder`: :class:`~robust_options.runs.RunFolder`: status, checkpoints, lock, prepare;
- :mod:`~robust_options._runs.build`: the build-or-resume step (nothing in the folder changes);
- :mod:`~robust_options._runs.execute`: the execute step (logger, callbacks, ``learn``, Ctrl-C, the final record);
- :mod:`~robust_options._runs.checkpoints`: resumable checkpoints, saved and loaded.

The first three are light (no torch, no SB3), as the CLI imports them when it starts; the last
three import the model's side of a run, which :func:`~robust_options.runs.train_run` loads on a
run's start.
"""
