"""The build-or-resume step of a run: resolve the configuration, check the folder against the request,
reconcile a resume with the run it continues, and build the model or load it from its checkpoint.

Nothing in the run folder is changed here (the execute step, :mod:`robust_options._runs.execute`,
changes it), so a refusal leaves the folder as it was.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import os
import platform
import warnings
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch

from robust_options import __version__
from robust_options._runs.checkpoints import load_checkpoint
from robust_options._runs.config import SHORT_ENV_NAMES, RunConfig, code_version, learning_rate_schedule, resolve_env_id
from robust_options._runs.errors import RunConfigError, RunFolderError
from robust_options._runs.folder import Checkpoint, RunFolder
from robust_options.algos.common.device import default_threads, fast_bf16_available
from robust_options.algos.common.schedules import CompletionGatedSchedule
from robust_options.algos.registry import AlgorithmSpec, get_algorithm
from robust_options.envs.core import get_multitask_env
from robust_options.eval.evaluate import default_evaluation_episodes, default_mcts_simulations, default_task_length
from robust_options.eval.rollouts import jsonable

__all__ = ["RESUME_KEYS", "Built", "build_or_resume", "now"]

#: The settings a resume must share with the run it continues (``steps`` may change).
RESUME_KEYS = ("env_id", "env_kwargs", "algo", "seed", "hyperparameters", "eval", "checkpoint_freq")
# What a model's constructor raises for an env or hyperparameters it cannot take.
_BUILD_ERRORS = (TypeError, ValueError, AssertionError, KeyError)


@dataclass
class Built:
    """What the execute step trains: the model on its env, the state it resumes from and the run's record.

    Attributes:
        config: the run, with a resumed run's own default frequencies.
        env_id, spec, tensorboard: the env id, the algorithm and whether to write tensorboard logs.
        record: ``run.json``'s contents to be (the configuration, versions and, resumed, the history).
        replaces: the folder holds a run this one replaces (``overwrite``).
        model, env: the model and the env it was built on (closed once training ends).
        state: the checkpoint's state file resumed from (``None``: a new run).
    """

    config: RunConfig
    env_id: str
    spec: AlgorithmSpec
    tensorboard: bool
    record: dict[str, Any]
    replaces: bool
    model: Any = None
    env: Any = None
    state: dict[str, Any] | None = None

    @property
    def resumed(self) -> bool:
        """Whether the model continues a checkpoint."""
        return self.state is not None


def now() -> str:
    """The time, as ``run.json`` records it."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def build_or_resume(config: RunConfig, folder: RunFolder, *, resume: bool, overwrite: bool) -> Built:
    """The model ``config`` trains in ``folder``: built afresh, or loaded from the checkpoint a resume continues.

    Called with the folder's lock held; changes nothing in the folder. :class:`RunConfigError` for a
    configuration that cannot be trained, :class:`RunFolderError` for a folder that refuses the request.
    """
    env_id = resolve_env_id(config.env)
    try:
        spec = get_algorithm(config.algo)
    except ValueError as error:
        raise RunConfigError(str(error), field="algo", named=True) from error
    hyperparameters = spec.hyperparameters(env_id, **config.hyperparameters)
    tensorboard = _use_tensorboard(config.tensorboard)
    status = folder.prepare(resume=resume, overwrite=overwrite)
    checkpoint = None
    if resume:
        previous = folder.read_run() or {}
        config = _with_the_run_s_defaults(config, previous)
        record = _record(config, env_id, spec.name, hyperparameters)
        checkpoint = _reconcile_resume(folder, config, previous, record)
    else:
        record = _record(config, env_id, spec.name, hyperparameters)
    built = Built(config, env_id, spec, tensorboard, record, replaces=status != "absent" and not resume)
    # Every core this process may use, unless told otherwise (torch's own default ignores affinity
    # and CPU quotas).
    torch.set_num_threads(config.threads or default_threads())
    built.env = _make_env(env_id, dict(config.env_kwargs))
    try:
        if checkpoint is None:
            built.model = _build_model(spec, built.env, env_id, config, hyperparameters)
        else:
            built.model, built.state = _load_model(built, folder, checkpoint)
        _check_learnable(built.model)
    except BaseException:
        built.env.close()
        raise
    return built


# ---------------------------------------------------------------------------------- resuming
def _with_the_run_s_defaults(config: RunConfig, previous: dict[str, Any]) -> RunConfig:
    """``config`` with the run's own settings where it leaves them to their defaults: the evaluation
    and checkpoint frequencies (those follow ``steps``, and a resume that raises ``steps`` keeps the
    run's) and the evaluation budget (the env's default may have changed since the run started: the
    run goes on with the budget its ``run.json`` records)."""
    evaluation = previous.get("eval") or {}
    mcts = (evaluation.get("adversary_kwargs") or {}).get("mcts") or {}

    def own(value: Any, recorded: Any) -> Any:
        return recorded if value is None else value

    return dataclasses.replace(
        config,
        eval_freq=own(config.eval_freq, evaluation.get("freq")),
        checkpoint_freq=own(config.checkpoint_freq, previous.get("checkpoint_freq")),
        eval_episodes=own(config.eval_episodes, evaluation.get("episodes")),
        mcts_simulations=own(config.mcts_simulations, mcts.get("n_simulations")),
    )


def _differences(before: Any, after: Any, key: str) -> list[tuple[str, Any, Any]]:
    """The settings where two records differ, dotted down to the differing leaves."""
    if isinstance(before, dict) and isinstance(after, dict):
        keys = list(dict.fromkeys([*before, *after]))
        return [item for name in keys for item in _differences(before.get(name), after.get(name), f"{key}.{name}")]
    return [] if before == after else [(key, before, after)]


def _reconcile_resume(
    folder: RunFolder, config: RunConfig, previous: dict[str, Any], record: dict[str, Any]
) -> Checkpoint:
    """Check a resume against the run it continues (``previous``, its ``run.json``); add that run's history
    to ``record``; return the checkpoint to resume from. :class:`RunFolderError` for a resume that differs."""
    differences = [item for key in RESUME_KEYS for item in _differences(jsonable(previous.get(key)), record[key], key)]
    if differences:
        details = "; ".join(f"{key}: run {before!r}, asked {after!r}" for key, before, after in differences)
        raise RunFolderError(
            f"the run in {folder.path} was configured differently ({details})", differences, field="resume"
        )
    checkpoint = folder.latest_checkpoint()
    assert checkpoint is not None  # RunFolder.prepare checked
    # An iteration-based algorithm (AROSAC, PAIRED) stopped in its last iteration checkpoints at
    # that iteration's end, past the run's own --steps: resumed with its own command, it finishes.
    if config.steps < checkpoint[0] and config.steps != previous.get("steps"):
        raise RunFolderError(
            f"{config.steps} is below the {checkpoint[0]} steps the run has trained already", field="steps"
        )
    record["started"] = previous.get("started", now())
    record["code_at_start"] = previous.get("code_at_start", previous.get("code"))
    record["machine_at_start"] = previous.get("machine_at_start", previous.get("machine"))
    resumed = {"from_steps": checkpoint[0], "at": now(), "exact": True, "code": record["code"],
               "machine": record["machine"]}  # fmt: skip
    record["resumed"] = [*previous.get("resumed", []), resumed]
    return checkpoint


def _load_model(built: Built, folder: RunFolder, checkpoint: Checkpoint) -> tuple[Any, dict[str, Any]]:
    """The model and state file of ``checkpoint``; a model that does not say its checkpoint holds all its
    training state resumes with a warning, recorded (``"exact": false``)."""
    steps, files = checkpoint
    where = f"the checkpoint at {steps} steps in {folder.path}"
    model, state = load_checkpoint(built.spec, built.env, built.env_id, files, built.record, where=where)
    if state.get("envs") is None and not getattr(model, "saves_all_training_state", False):
        message = (
            f"resume: {built.spec.name} continues from the checkpoint at {steps} steps, but maybe not exactly "
            "as an uninterrupted run would: the model does not say that its checkpoint holds all its "
            "training state (saves_all_training_state)"
        )
        warnings.warn(message, RuntimeWarning, stacklevel=3)
        built.record["resumed"][-1]["exact"] = False
        built.record.setdefault("warnings", []).append(message)
    return model, state


# ---------------------------------------------------------------------------------- building
def _make_env(env_id: str, env_kwargs: dict[str, Any]) -> gym.Env:
    if "max_episode_steps" in env_kwargs and env_kwargs["max_episode_steps"] is None:
        # gymnasium.make reads None as "the registered cap"; -1 is its "no cap".
        raise RunConfigError(
            "max_episode_steps=None keeps the registered cap; max_episode_steps=-1 lifts it",
            field="env_kwargs.max_episode_steps",
        )
    try:
        env = gym.make(env_id, **env_kwargs)
    except (ImportError, TypeError, ValueError, gym.error.Error) as error:
        raise RunConfigError(f"could not make {env_id} with env_kwargs {env_kwargs}: {error}", field="env") from error
    try:
        get_multitask_env(env)
    except TypeError:
        env.close()
        raise RunConfigError(
            f"{env_id} is not a multi-task env (robust_options.envs.core.MultiTaskEnv); the algorithms "
            f"here train options on one, such as {', '.join(SHORT_ENV_NAMES.values())}",
            field="env",
        ) from None
    return env


def _build_model(spec: AlgorithmSpec, env: Any, env_id: str, config: RunConfig, hyperparameters: dict[str, Any]):
    """``spec``'s model on ``env``; :class:`RunConfigError` naming the culprit if it cannot be built:
    the hyperparameters, or the env (the algorithm does not take it, whatever its hyperparameters)."""
    # A copy: SB3 fills nested dicts (policy_kwargs) in place, which would change the registry's defaults.
    given = copy.deepcopy(hyperparameters)
    if "learning_rate" in given:
        given["learning_rate"] = learning_rate_schedule(given["learning_rate"])
    try:
        return spec.make(env, seed=config.seed, verbose=config.verbose, **given)
    except _BUILD_ERRORS as error:
        failure = error
    # Is it the hyperparameters, or does the algorithm not take this env at all? Only a build with
    # the registry's defaults tells, for any algorithm (an AlgorithmSpec says nothing of the spaces
    # it takes); without overrides, the build that failed was that one.
    if config.hyperparameters:
        try:
            spec.make(env, seed=config.seed, verbose=0, **copy.deepcopy(spec.hyperparameters(env_id)))
        except _BUILD_ERRORS as plain:
            failure = plain
        else:
            raise RunConfigError(
                f"could not build {spec.name} with hyperparameters {hyperparameters}: {failure}",
                field="hyperparameters",
            ) from failure
    hint = ""
    if isinstance(env.action_space, gym.spaces.Discrete):
        hint = (
            "; the registered algorithms all act in continuous (Box) action spaces: a finite env "
            "(robust_options.envs.finite, such as RobustGridRooms-v0) is solved by the solvers of "
            "robust_options.algos.tabular (value_iteration, robust_q_learning), not through this command"
        )
    raise RunConfigError(
        f"{spec.name} cannot train on {env_id} ({env.action_space} actions): {failure}{hint}", field="env"
    ) from failure


def _check_learnable(model: Any) -> None:
    """Catch hyperparameter values SB3 only trips over inside ``learn`` (e.g. a string learning rate)."""
    if isinstance(getattr(model, "learning_rate", None), CompletionGatedSchedule) and not getattr(
        model, "reports_completions", False
    ):
        raise RunConfigError(
            f"learning_rate {{'schedule': 'after_completions', ...}} follows the options' completions, which "
            f"{type(model).__name__} does not report (ROSAC does); use {{'schedule': 'linear', ...}}",
            field="hyperparameters.learning_rate",
        )
    schedule = getattr(model, "lr_schedule", None)
    if callable(schedule):
        try:
            value = float(schedule(1.0))
        except (TypeError, ValueError) as error:
            raise RunConfigError(
                f"learning_rate must be a number or a schedule, got {error}", field="hyperparameters.learning_rate"
            ) from error
        if not np.isfinite(value) or value <= 0:
            raise RunConfigError(
                f"learning_rate must be positive and finite, got {value}", field="hyperparameters.learning_rate"
            )


def _tensorboard_available() -> bool:
    try:  # an optional dependency: imported here to see whether it is installed
        import tensorboard  # noqa: F401
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError:
        return False
    return True


def _use_tensorboard(requested: bool | None) -> bool:
    available = _tensorboard_available()
    if requested and not available:
        raise RunConfigError(
            "tensorboard is not installed (pip install tensorboard), drop --tensorboard", field="tensorboard"
        )
    return available if requested is None else bool(requested)


# ---------------------------------------------------------------------------------- the record
def _record(config: RunConfig, env_id: str, spec_name: str, hyperparameters: dict[str, Any]) -> dict[str, Any]:
    """``run.json``'s contents for ``config``: the configuration, versions, code and machine.

    The evaluation is recorded as it runs: the budget and task length a config leaves to the env
    (``None``) are the env's numbers, so a results folder always says what its evaluations cost.
    """
    adversary_kwargs = {}
    if "mcts" in config.eval_adversaries:
        simulations = config.mcts_simulations
        adversary_kwargs["mcts"] = {
            "n_simulations": default_mcts_simulations(env_id) if simulations is None else simulations,
            "n_parallel": config.mcts_parallel,
        }
    return {
        "env": config.env,
        "env_id": env_id,
        "env_kwargs": jsonable(config.env_kwargs),
        "algo": spec_name,
        "seed": int(config.seed),
        "steps": int(config.steps),
        "hyperparameters": jsonable(hyperparameters),
        "version": __version__,
        "versions": _versions(),
        "code": code_version(),
        "machine": _machine(),
        "eval": {
            "freq": config.resolved_eval_freq,
            "episodes": default_evaluation_episodes(env_id) if config.eval_episodes is None else config.eval_episodes,
            "length": config.eval_length or default_task_length(env_id),
            "adversaries": list(config.eval_adversaries),
            "seed": config.eval_seed,
            "adversary_kwargs": adversary_kwargs,
        },
        "checkpoint_freq": config.resolved_checkpoint_freq,
        "torch_threads": config.threads,  # None: every core the process may use (default_threads)
        "command": list(config.command),
    }


def _versions() -> dict[str, str]:
    return {
        "robust_options": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
    }


def _machine() -> dict[str, Any]:
    """The machine a run trains on: results depend on it (``precision="auto"`` takes bfloat16 only
    where the CPU multiplies it natively), so a run's record says which it was."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as file:
            cpu = next((line.split(":", 1)[1].strip() for line in file if line.startswith("model name")), cpu)
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "fast_bf16": fast_bf16_available("cpu"),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
