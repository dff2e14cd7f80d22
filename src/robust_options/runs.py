"""Training runs in a folder: start, checkpoint, interrupt, resume; what ``robust-options train`` runs.

A run folder (``RunConfig.out``) holds:

* ``run.json``: the configuration, versions and ``status`` (``running``, ``interrupted``,
  ``finished``), rewritten atomically at each change;
* ``eval.csv``: one row per periodic robust evaluation (:class:`~robust_options.eval.RobustEvalCallback`);
* ``logs/``: SB3's logger output, ``progress.csv`` (a resumed run writes
  ``progress_from_<steps>.csv``) and tensorboard event files in ``logs/tensorboard/`` when
  tensorboard is installed;
* ``checkpoints/model_<steps>_steps.zip`` with, for resuming, ``model_replay_buffer_<steps>_steps.pkl``
  (off-policy algorithms) and ``model_state_<steps>_steps.pkl`` (random generator states, the
  training env's state, the evaluation schedule); the state file is written last, so a checkpoint
  without one is incomplete and never resumed from;
* ``model.zip``: the final model (or, for an interrupted run, the model when it stopped);
* ``best_model.zip`` and ``best_model.json``: the model of the evaluation with the best worst-case
  success rate (:func:`~robust_options.eval.callbacks.worst_case_score`; ties keep the earlier),
  and which evaluation that was (runs that evaluate only).

Every file is written atomically (:mod:`robust_options._io`).

**Checkpoints are taken where training can be resumed exactly.** For an SB3 off-policy algorithm
(SAC, ROSAC) a checkpoint is saved at the start of a rollout: the previous step's transition is
stored, its gradient steps are done and ``_last_obs`` is the observation the next action is chosen
from. The episode in progress is saved with it (the training env objects are pickled, with their
``np_random``, which the adversaries draw from), and so are the python, numpy and torch global
generator states and the action space's generator (SB3's warm-up actions). Resuming loads all of
it and calls ``learn(..., reset_num_timesteps=False)``, so a resumed run takes the same actions,
samples the same batches and writes the same evaluation rows and parameters as an uninterrupted
one, on CPU (``tests/test_runs.py`` checks equality). For AROSAC, DAGGER and NAIVE a checkpoint is
saved after a whole iteration (``model.at_resumable_point``), with every subtask SAC's replay
buffer, optimiser states and step counters, and resumes exactly too; so do MADDPG and PAIRED. A
model that does not say it saves all its training state (``saves_all_training_state``: another
package's algorithm) resumes with a warning and ``"exact": false`` in ``resumed``.

**Ctrl-C** (SIGINT, when ``train_run`` runs in the main thread): the first one finishes the current
step, saves a checkpoint there (if checkpoints are on), ``model.zip``, sets ``status`` to
``interrupted`` and raises :class:`KeyboardInterrupt`; a second one stops at once (``model.zip`` is
then the model as it was; resuming goes back to the latest checkpoint).

**What ``--resume`` trusts.** A checkpoint is three files: the SB3 model zip, the replay buffer
and the state file (pickles, as SB3's own replay buffer file is). Resuming reads them without
running code from the folder (:mod:`robust_options._safe_pickle`: only classes and data of the
packages a run is built from, and of the run's own env, are read; a file naming anything else
is refused); the zip and the buffer must be the very files saved with the state file (the
SHA-256 it records), and the state file must be this run's (algorithm, env, seed and
hyperparameters as ``run.json`` says). A damaged or foreign file is refused with its name.

**Is a run alive?** ``train_run`` holds an exclusive lock on ``DIR/.lock`` (``filelock``: an
``flock`` on POSIX, :func:`robust_options._io.exclusive_lock`) while it runs; the operating system
drops it when the process ends, however it ends. :func:`run_status` reads a ``running`` run whose
lock is free as ``interrupted`` (the process died without saying so).

**In steps.** :func:`train_run` checks the configuration (:meth:`RunConfig.check`), takes the
folder's lock (:meth:`RunFolder.lock`), then runs the build-or-resume step (the configuration
resolved, the folder checked against the request, a resume reconciled with the run it continues,
the model built or loaded: nothing in the folder changes, so a refusal leaves it as it was) and the
execute step (the folder cleared or continued, the logger and callbacks, ``learn``, the record of
how it ended). Refusals are :class:`RunConfigError` and :class:`RunFolderError`, whose ``field``
names the setting at fault.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from robust_options._runs.config import (
    ADVERSARIES,
    SHORT_ENV_NAMES,
    RunConfig,
    code_version,
    learning_rate_schedule,
    resolve_env_id,
)
from robust_options._runs.errors import RunConfigError, RunFolderError
from robust_options._runs.folder import RunFolder, latest_checkpoint, run_status

__all__ = [
    "ADVERSARIES",
    "SHORT_ENV_NAMES",
    "RunConfig",
    "RunConfigError",
    "RunFolder",
    "RunFolderError",
    "code_version",
    "latest_checkpoint",
    "learning_rate_schedule",
    "resolve_env_id",
    "run_status",
    "train_run",
]


def train_run(
    config: RunConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    callbacks: Sequence[Any] = (),
    log: Callable[[str], None] | None = print,
) -> dict[str, Any]:
    """Train ``config`` in its run folder; return the final ``run.json`` contents.

    Args:
        config: the run.
        resume: continue the interrupted run in ``config.run_dir`` from its latest checkpoint to
            ``config.steps`` (its configuration must match, ``steps`` aside).
        overwrite: clear the run folder first (only a run folder: one with ``run.json``).
        callbacks: more SB3 callbacks, called after the evaluation and checkpoint ones.
        log: where progress lines go (``None``: nowhere).

    Raises:
        RunFolderError: the folder refuses the request; nothing was changed.
        RunConfigError: the env or algorithm cannot be built as configured.
        KeyboardInterrupt: after saving, on Ctrl-C (``run.json`` then says ``interrupted``).
    """
    config.check()
    if resume and overwrite:
        raise RunFolderError(
            "resume and overwrite exclude each other (one continues a run, one discards it)", field="resume"
        )
    # The model's side of a run (torch, SB3) is imported on a run's start, not with this module:
    # the CLI imports this module when it starts (RunConfig), and its --help stays fast.
    from robust_options._runs import build, execute

    folder = RunFolder(config.run_dir)
    with folder.lock():
        built = build.build_or_resume(config, folder, resume=resume, overwrite=overwrite)
        return execute.execute(built, folder, callbacks=callbacks, log=log)
