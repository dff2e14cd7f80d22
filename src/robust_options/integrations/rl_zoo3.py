"""The RL Baselines3 Zoo (rl-zoo3) with robust-options' algorithms, hyperparameters and robust evaluation.

rl-zoo3 (``pip install robust-options[zoo]``) trains, replays and tunes SB3 algorithms from
per-algorithm yaml files. :func:`register` adds to it:

* ROSAC, ROSAC_a, AROSAC, DAGGER and NAIVE to its ``ALGOS`` (the names of
  :data:`robust_options.algos.registry.ALGORITHMS`); the other registry entries stay out: ``sac``
  is rl-zoo3's own, and MADDPG and PAIRED train on the stagewise game (two players, their own
  env wrappers), which rl-zoo3's single-agent ``VecEnv`` cannot drive. AROSAC's family enters as
  same-named subclasses (:func:`zoo_class`; their files load with ``AROSAC.load``) that drop the
  CSV of rl-zoo3's ``Monitor``: AROSAC's workers pickle the env, which an open file prevents;
* a hyperparameter yaml per algorithm with one entry per env (``RobustRooms-v0``,
  ``RobustF110-v0``), shipped in ``robust_options/integrations/hyperparams``: the paper's settings
  of the env table (:mod:`robust_options.envs.registry`), used as ``--conf-file`` unless one is given;
* an optuna search space per algorithm around those settings (``-optimize``);
* the robust-success objective: for robust-options models, rl-zoo3's trial evaluation
  (``TrialEvalCallback``, every ``n_timesteps / --n-evaluations`` steps) and its ``--eval-freq``
  evaluation (``EvalCallback``, which keeps ``best_model.zip``) score the probability of completing
  a whole task against the MCTS (default) or exhaustive adversary
  (:func:`robust_options.eval.evaluate`, ``--eval-episodes`` episodes), instead of the mean reward on
  tasks the env draws at random, and write them to ``evaluations.npz`` as SB3's ``EvalCallback``
  does (each episode's task success as ``results``), so rl-zoo3's ``plots.all_plots`` draws the
  robust success curve. Other algorithms evaluate as rl-zoo3 always does.

The launcher runs rl-zoo3's own command lines after registering (``train``, ``enjoy``, and the
scripts ``record_video``, ``record_training`` and ``push_to_hub``)::

    python -m robust_options.integrations.rl_zoo3 train --algo rosac --env RobustRooms-v0 -f logs
    python -m robust_options.integrations.rl_zoo3 enjoy --algo rosac --env RobustRooms-v0 -f logs --no-render
    python -m robust_options.integrations.rl_zoo3 record_video --algo rosac --env RobustRooms-v0 -f logs -n 500
    python -m robust_options.integrations.rl_zoo3 train --algo rosac --env RobustRooms-v0 -optimize \\
        --n-trials 20 --n-evaluations 2 --robust-adversary mcts --mcts-simulations 1000

Its own options (taken out before rl-zoo3 parses the rest): ``--robust-adversary {mcts,exhaustive}``,
``--robust-length N`` (subtasks per evaluation task; default the paper's for the env),
``--robust-seed S`` (the evaluation seed, the same at every evaluation), ``--mcts-simulations N``
(default the env's, :func:`robust_options.eval.default_mcts_simulations`: 1000 on Rooms) and
``--exhaustive-max-tasks N``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from robust_options._validation import positive_int

__all__ = [
    "COMMANDS",
    "ZOO_ALGORITHMS",
    "ZOO_CONFIGS",
    "RobustObjective",
    "config_path",
    "convert_robust_params",
    "episode_outcomes",
    "main",
    "register",
    "robust_evaluation",
    "sample_robust_params",
    "zoo_class",
]

# rl-zoo3 name -> (module under robust_options.algos, class)
ZOO_ALGORITHMS: dict[str, tuple[str, str]] = {
    "rosac": ("rosac", "ROSAC"),
    "rosac_a": ("rosac", "ROSAC_a"),
    "arosac": ("arosac", "AROSAC"),
    "dagger": ("arosac", "DAGGER"),
    "naive": ("arosac", "NAIVE"),
}

# The algorithms with a shipped yaml: robust-options' own, and rl-zoo3's SAC on robust-options' envs.
ZOO_CONFIGS = (*ZOO_ALGORITHMS, "sac")

# The launcher's commands: rl-zoo3's entry points (train, enjoy) and its scripts run as modules.
COMMANDS = ("train", "enjoy", "record_video", "record_training", "push_to_hub")
_MODULE = "robust_options.integrations.rl_zoo3"

# The search space's network choices, by the name optuna records.
_NET_ARCHS: dict[str, list[int]] = {"small": [64, 64], "medium": [128, 128], "big": [256, 256]}


@dataclass
class RobustObjective:
    """How robust-options models are scored in rl-zoo3's evaluations (set by the launcher's options).

    Attributes:
        adversary: ``"mcts"`` or ``"exhaustive"``.
        length: subtasks per evaluation task (``None``: the paper's for the env).
        seed: evaluation seed, the same at every evaluation (common random numbers across trials).
        adversary_kwargs: the adversary's constructor kwargs, e.g. ``{"n_simulations": 1000}``
            (MCTS without ``n_simulations``: the env's budget, 1000 on Rooms).
    """

    adversary: str = "mcts"
    length: int | None = None
    seed: int = 0
    adversary_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.adversary not in ("mcts", "exhaustive"):
            raise ValueError(f"adversary must be 'mcts' or 'exhaustive', got {self.adversary!r}")
        positive_int(self.length, "length", allow_none=True)


OBJECTIVE = RobustObjective()


def config_path(algo: str) -> str:
    """The shipped rl-zoo3 hyperparameter yaml of ``algo`` (one of :data:`ZOO_ALGORITHMS`, or ``"sac"``,
    the SAC baseline on robust-options' envs)."""
    if algo not in ZOO_CONFIGS:
        raise ValueError(f"algo: no rl-zoo3 hyperparameters for {algo!r}; known are {sorted(ZOO_CONFIGS)}")
    return str(resources.files("robust_options.integrations") / "hyperparams" / f"{algo}.yml")


def _algorithm_class(algo: str) -> type:
    module, name = ZOO_ALGORITHMS[algo]
    return getattr(importlib.import_module(f"robust_options.algos.{module}"), name)


def _is_robust_model(model: Any) -> bool:
    return isinstance(model, tuple(_algorithm_class(algo) for algo in ZOO_ALGORITHMS))


def _drop_monitor_files(env: Any) -> Any:
    """Close and drop the CSV file of every SB3 ``Monitor`` in ``env`` (a ``DummyVecEnv`` or an env); ``env``.

    rl-zoo3 logs training episodes through a ``Monitor`` writing ``0.monitor.csv``. AROSAC's
    workers step copies of the env (pickled: an open file cannot be), never the env itself, so
    that file would stay empty anyway.
    """
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    for inner in env.envs if isinstance(env, DummyVecEnv) else [env]:
        while isinstance(inner, gym.Wrapper):
            if isinstance(inner, Monitor) and inner.results_writer is not None:
                inner.results_writer.close()
                inner.results_writer = None
            inner = inner.env
    return env


_ZOO_CLASSES: dict[str, type] = {}


def zoo_class(algo: str) -> type:
    """The class rl-zoo3 builds for ``algo``: the algorithm itself, or for AROSAC and its baselines a subclass
    of the same name (same files) whose env's ``Monitor`` CSV is dropped (:func:`_drop_monitor_files`).
    """
    cls: Any = _algorithm_class(algo)
    if ZOO_ALGORITHMS[algo][0] != "arosac":
        return cls
    if algo not in _ZOO_CLASSES:

        def __init__(self: Any, policy: Any = "MultiTaskPolicy", env: Any = None, **kwargs: Any) -> None:
            cls.__init__(self, policy, None if env is None else _drop_monitor_files(env), **kwargs)

        def set_env(self: Any, env: Any, force_reset: bool = True) -> None:
            cls.set_env(self, _drop_monitor_files(env), force_reset=force_reset)

        namespace = {"__init__": __init__, "set_env": set_env, "__doc__": cls.__doc__, "__module__": __name__}
        _ZOO_CLASSES[algo] = type(cls.__name__, (cls,), namespace)
    return _ZOO_CLASSES[algo]


def convert_robust_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Optuna's recorded parameters -> the algorithm's keyword arguments (rl-zoo3's ``HYPERPARAMS_CONVERTER``)."""
    params = dict(sampled_params)
    net_arch = params.pop("net_arch")
    params["policy_kwargs"] = {"net_arch": list(_NET_ARCHS[net_arch])}
    return params


def sample_robust_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """rl-zoo3's ``HYPERPARAMS_SAMPLER`` entry for the robust-options algorithms.

    The ranges bracket the paper's two settings (Rooms: learning rate 1e-2, entropy weight 0.05,
    100 rows per subtask, [64, 64]; F1/10th: 1e-3, 0.06, 128, [128, 128]; paper, Appendix
    "Experimental Details") by a factor of ten in the rates and two in the sizes.
    """
    sampled = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-1, log=True),
        "ent_coef": trial.suggest_float("ent_coef", 0.005, 0.5, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 100, 128, 256]),
        "net_arch": trial.suggest_categorical("net_arch", list(_NET_ARCHS)),
    }
    return convert_robust_params(sampled)


def robust_evaluation(callback: Any) -> Any:
    """Evaluate ``callback.model`` as the objective says; ``EvaluationResult``.

    ``callback`` is one of rl-zoo3's evaluation callbacks: its ``eval_env`` names the env (id and
    constructor kwargs), ``n_eval_episodes`` the episodes and ``deterministic`` the actions.
    """
    from robust_options.eval import evaluate

    spec = callback.eval_env.get_attr("spec", [0])[0]
    if spec is None:
        raise ValueError("eval_env: the robust evaluation needs an env made from a registered id")
    return evaluate(
        callback.model,
        spec.id,
        OBJECTIVE.adversary,
        length=OBJECTIVE.length if OBJECTIVE.length is not None else _default_length(spec.id),
        n_episodes=int(callback.n_eval_episodes),
        seed=OBJECTIVE.seed,
        deterministic=bool(callback.deterministic),
        env_kwargs=dict(spec.kwargs or {}),
        adversary_kwargs=dict(OBJECTIVE.adversary_kwargs),
        progress_bar=False,
    )


def _default_length(env_id: str) -> int:
    from robust_options.eval.evaluate import default_task_length

    return int(default_task_length(env_id))


def episode_outcomes(result: Any) -> tuple[list[float], list[int]]:
    """Per episode of ``result`` (an ``EvaluationResult``): whether it completed the task (1/0), and the
    subtasks it completed, from the failure counts by position (an episode failing at position ``p``
    completed ``p``); successes first."""
    completed = [int(result.length)] * int(result.successes)
    for position, failures in enumerate(result.failures_by_position):
        completed += [position] * int(failures)
    if len(completed) != int(result.n_episodes):
        raise ValueError(f"result: {len(completed)} episodes in its counts, {result.n_episodes} in n_episodes")
    return [1.0 if n == int(result.length) else 0.0 for n in completed], completed


def _save_evaluations(callback: Any, result: Any) -> None:
    """Append ``result`` to the callback's ``evaluations.npz`` (SB3's ``EvalCallback`` file, where rl-zoo3's
    plots read it): ``timesteps``, ``results`` (each episode's task success, 1/0: the score rl-zoo3's
    ``all_plots`` averages), ``successes`` (the same, as booleans) and ``subtasks_completed``. SB3's
    ``ep_lengths`` (env steps per episode) are not known per episode here and are left out."""
    successes, completed = episode_outcomes(result)
    callback.evaluations_timesteps.append(callback.num_timesteps)
    callback.evaluations_results.append(successes)
    callback.evaluations_successes.append([bool(s) for s in successes])
    callback._robust_subtasks_completed = [*getattr(callback, "_robust_subtasks_completed", []), completed]
    np.savez(
        callback.log_path,
        timesteps=callback.evaluations_timesteps,
        results=callback.evaluations_results,
        successes=callback.evaluations_successes,
        subtasks_completed=callback._robust_subtasks_completed,
    )


def _record(callback: Any, result: Any) -> float:
    """Log ``result`` where rl-zoo3 reads its evaluations (the logger, ``evaluations.npz``); save the best
    model; its success rate."""
    if getattr(callback, "log_path", None) is not None:
        _save_evaluations(callback, result)
    rate = float(result.success_rate)
    callback.last_mean_reward = rate
    callback.logger.record("eval/robust_success_rate", rate)
    callback.logger.record("eval/robust_adversary", result.adversary)
    callback.logger.dump(callback.num_timesteps)
    if callback.verbose >= 1:
        print(f"Eval num_timesteps={callback.num_timesteps}, robust success ({result.adversary}): {rate:.3f}")
    if rate > callback.best_mean_reward:
        callback.best_mean_reward = rate
        if callback.best_model_save_path is not None:
            callback.model.save(os.path.join(callback.best_model_save_path, "best_model"))
        if callback.callback_on_new_best is not None:
            callback.callback_on_new_best.on_step()
    return rate


def _due(callback: Any) -> bool:
    # Env steps, not callback calls: AROSAC's callbacks see every step, but in bursts per iteration.
    if callback.eval_freq <= 0 or callback.num_timesteps < callback._robust_next:
        return False
    while callback._robust_next <= callback.num_timesteps:
        callback._robust_next += callback.eval_freq
    return True


_CLASSES: dict[str, type] = {}


def _callback_classes() -> tuple[type, type]:
    """The robust subclasses of rl-zoo3's ``EvalCallback`` and ``TrialEvalCallback`` (built on first use)."""
    if _CLASSES:
        return _CLASSES["eval"], _CLASSES["trial"]
    from rl_zoo3.callbacks import TrialEvalCallback
    from stable_baselines3.common.callbacks import EvalCallback

    class RobustEvalCallback(EvalCallback):
        """rl-zoo3's ``--eval-freq`` evaluation; robust success for robust-options models."""

        def _init_callback(self) -> None:
            super()._init_callback()
            self._robust_next = self.eval_freq

        def _on_step(self) -> bool:
            if not _is_robust_model(self.model):
                return super()._on_step()
            if _due(self):
                _record(self, robust_evaluation(self))
            return True

    class RobustTrialEvalCallback(TrialEvalCallback):
        """rl-zoo3's trial evaluation; the trial's value is the robust success rate for robust-options models.

        The trial's user attributes record the adversary, the episodes and the interval of the last
        evaluation (``robust_adversary``, ``robust_n_episodes``, ``robust_length``,
        ``robust_success_interval``, ``robust_worst_task``).
        """

        def _init_callback(self) -> None:
            super()._init_callback()
            self._robust_next = self.eval_freq

        def _on_step(self) -> bool:
            if not _is_robust_model(self.model):
                return super()._on_step()
            if _due(self):
                self._evaluate_and_report()
                if self.trial.should_prune():
                    self.is_pruned = True
                    return False
            return True

        def _on_training_end(self) -> None:
            # A run shorter than one evaluation period still gives its trial a robust value.
            if _is_robust_model(self.model) and self.eval_idx == 0 and not self.is_pruned:
                self._evaluate_and_report()

        def _evaluate_and_report(self) -> None:
            result = robust_evaluation(self)
            rate = _record(self, result)
            self.eval_idx += 1
            self.trial.report(rate, self.eval_idx)
            for key, value in (
                ("robust_adversary", result.adversary),
                ("robust_n_episodes", int(result.n_episodes)),
                ("robust_length", int(result.length)),
                ("robust_seed", int(OBJECTIVE.seed)),
                ("robust_success_interval", [float(v) for v in result.success_interval]),
                ("robust_worst_task", None if result.worst_task is None else list(result.worst_task)),
            ):
                self.trial.set_user_attr(key, value)

    _CLASSES.update(eval=RobustEvalCallback, trial=RobustTrialEvalCallback)
    return RobustEvalCallback, RobustTrialEvalCallback


def register() -> None:
    """Add the robust-options algorithms, samplers and robust evaluations to rl-zoo3 (idempotent).

    rl-zoo3 has no plug-in hook for evaluation, so the two callback classes its ``ExperimentManager``
    builds are replaced in that module by subclasses that behave exactly as before for any other
    algorithm.
    """
    try:
        import rl_zoo3.exp_manager as exp_manager
        import rl_zoo3.hyperparams_opt as hyperparams_opt
        import rl_zoo3.utils as zoo_utils
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError("the rl-zoo3 integration needs rl_zoo3: pip install 'robust-options[zoo]'") from error
    from robust_options.envs import register_envs

    register_envs()
    for algo in ZOO_ALGORITHMS:
        zoo_utils.ALGOS[algo] = zoo_class(algo)
        hyperparams_opt.HYPERPARAMS_SAMPLER[algo] = sample_robust_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[algo] = convert_robust_params
    eval_class, trial_class = _callback_classes()
    setattr(exp_manager, "EvalCallback", eval_class)  # noqa: B010  (a module global, replaced on purpose)
    setattr(exp_manager, "TrialEvalCallback", trial_class)  # noqa: B010


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m robust_options.integrations.rl_zoo3",
        description="rl-zoo3's scripts with robust-options' algorithms; other options go to rl-zoo3.",
    )
    parser.add_argument("command", choices=list(COMMANDS))
    parser.add_argument("--robust-adversary", choices=["mcts", "exhaustive"], default="mcts")
    parser.add_argument("--robust-length", type=int, default=None, help="subtasks per evaluation task")
    parser.add_argument("--robust-seed", type=int, default=0, help="evaluation seed")
    parser.add_argument(
        "--mcts-simulations",
        type=int,
        default=None,
        help="MCTS simulations per evaluation (default: the env's, 1000 on Rooms)",
    )
    parser.add_argument("--exhaustive-max-tasks", type=int, default=None, help="refuse larger task spaces")
    return parser


def _shipped_entries(algo: str) -> dict[str, Any]:
    """The shipped yaml of ``algo``: env id -> hyperparameters."""
    import yaml

    with open(config_path(algo)) as handle:
        return dict(yaml.safe_load(handle) or {})


def _learning_starts_warning(algo: str, env_id: str | None, n_timesteps: int, params: Sequence[str]) -> str | None:
    """Why a ``train`` of ``n_timesteps`` with the shipped yaml would make no gradient update, or ``None``."""
    entry = dict(_shipped_entries(algo).get(env_id or "", {}) or {})
    for param in params:  # rl-zoo3's -params key:value overrides
        key, _, value = str(param).partition(":")
        if key == "learning_starts" and value.strip().lstrip("-").isdigit():
            entry["learning_starts"] = int(value)
    steps = n_timesteps if n_timesteps > 0 else entry.get("n_timesteps")
    starts = entry.get("learning_starts")
    if not isinstance(steps, int) or not isinstance(starts, int) or steps > starts:
        return None
    return (
        f"learning_starts={starts} >= --n-timesteps {steps}: {algo} collects experience but makes no gradient "
        f"update; add -params learning_starts:{max(steps // 10, 1)} (or train longer)"
    )


def main(argv: Sequence[str] | None = None) -> None:
    """Register (:func:`register`), then run rl-zoo3's ``train`` or ``enjoy`` on the remaining arguments."""
    args, rest = _parser().parse_known_args(list(sys.argv[1:] if argv is None else argv))
    adversary_kwargs: dict[str, Any] = {}
    if args.mcts_simulations is not None:
        if args.robust_adversary != "mcts":
            raise ValueError("--mcts-simulations: only with --robust-adversary mcts")
        adversary_kwargs["n_simulations"] = args.mcts_simulations
    if args.exhaustive_max_tasks is not None:
        if args.robust_adversary != "exhaustive":
            raise ValueError("--exhaustive-max-tasks: only with --robust-adversary exhaustive")
        adversary_kwargs["max_tasks"] = args.exhaustive_max_tasks
    global OBJECTIVE
    OBJECTIVE = RobustObjective(args.robust_adversary, args.robust_length, args.robust_seed, adversary_kwargs)
    register()
    algo_parser = argparse.ArgumentParser(add_help=False)
    algo_parser.add_argument("--algo", default="ppo")
    algo_parser.add_argument("--env", default=None)
    algo_parser.add_argument("--conf-file", "-conf", default=None)
    algo_parser.add_argument("-n", "--n-timesteps", type=int, default=-1)
    algo_parser.add_argument("-params", "--hyperparams", nargs="+", default=[])
    known, _ = algo_parser.parse_known_args(rest)
    shipped = known.algo in ZOO_ALGORITHMS or (known.algo == "sac" and known.env in _shipped_entries("sac"))
    if args.command == "train" and shipped and known.conf_file is None:
        rest = [*rest, "--conf-file", config_path(known.algo)]
        warning = _learning_starts_warning(known.algo, known.env, known.n_timesteps, known.hyperparams)
        if warning is not None:
            print(f"warning: {warning}", file=sys.stderr)
    sys.argv = [f"rl_zoo3 {args.command}", *rest]
    if args.command == "train":
        from rl_zoo3.train import train

        train()
    elif args.command == "enjoy":
        from rl_zoo3.enjoy import enjoy

        enjoy()
    else:
        _run_script(args.command)


def _run_script(command: str) -> None:
    """Run rl-zoo3's script module ``command`` as ``python -m rl_zoo3.<command>`` would, in this process
    (where :func:`register` has run); ``record_training``'s ``record_video`` children go through this
    launcher too, so they know robust-options' algorithms."""
    import runpy
    import shutil
    import subprocess
    import tempfile
    from unittest import mock

    call = subprocess.call

    def registered_call(cmd: Any, *args: Any, **kwargs: Any) -> int:
        if isinstance(cmd, list) and cmd[1:3] == ["-m", "rl_zoo3.record_video"]:
            cmd = [sys.executable, "-m", _MODULE, "record_video", *cmd[3:]]
        return call(cmd, *args, **kwargs)

    with tempfile.TemporaryDirectory() as tools, mock.patch.object(subprocess, "call", registered_call):
        if command == "record_training" and shutil.which("ffmpeg") is None:
            _put_ffmpeg_on_path(tools)
        try:
            runpy.run_module(f"rl_zoo3.{command}", run_name="__main__", alter_sys=True)
        except ImportError as error:
            # rl-zoo3 2.9's push_to_hub imports names sb3-team-hf-integration 3.2 no longer has.
            raise SystemExit(
                f"{command}: rl-zoo3's script does not import with the installed packages ({error}); "
                "that is between rl-zoo3 and its dependencies (for push_to_hub, its huggingface_sb3), "
                "not robust-options'"
            ) from error


def _put_ffmpeg_on_path(folder: str) -> None:
    """``record_training`` joins its clips with the ``ffmpeg`` program: where none is installed, the
    one imageio-ffmpeg ships (the ``video`` extra) is linked into ``folder``, put first on ``PATH``."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise SystemExit(
            "record_training needs the ffmpeg program: install it, or pip install 'robust-options[video]' "
            "(imageio-ffmpeg ships one)"
        ) from None
    os.symlink(imageio_ffmpeg.get_ffmpeg_exe(), os.path.join(folder, "ffmpeg"))
    os.environ["PATH"] = folder + os.pathsep + os.environ.get("PATH", "")


if __name__ == "__main__":
    main()
