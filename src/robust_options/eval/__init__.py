"""Evaluation of option sets against adversaries (paper, Section 5).

* :func:`evaluate`: whole tasks against a ``"random"``, ``"mcts"`` or ``"exhaustive"`` adversary
  (or any adversary object), batched over env copies; returns an :class:`EvaluationResult`.
* :class:`MCTSAdversary`, :class:`ExhaustiveAdversary`, :class:`RandomAdversary`: the adversaries.
* :func:`wilson_interval`: the 95% interval of a success rate; :func:`iqm_interval`: the
  interquartile mean over seeds and its bootstrap interval (rliable).
* :class:`RobustEvalCallback`: periodic evaluation during training, to a CSV and SB3's logger.
* :func:`plot_learning_curves`, :func:`learning_curves`, :func:`load_eval_csv`: the paper's three
  panels from those CSV logs.

The callback (Stable-Baselines3, torch) and the plots (matplotlib) are imported on first use.
"""

from __future__ import annotations

from robust_options._lazy import lazy_exports
from robust_options.eval.adversaries import (
    ExhaustiveAdversary,
    MCTSAdversary,
    MCTSNode,
    MCTSSearchResult,
    MCTSTreeWalk,
    RandomAdversary,
    count_tasks,
    enumerate_tasks,
)
from robust_options.eval.evaluate import (
    DEFAULT_TASK_LENGTHS,
    EvaluationResult,
    default_evaluation_episodes,
    default_mcts_simulations,
    default_task_length,
    evaluate,
)
from robust_options.eval.rollouts import EnvPool, EpisodeOutcome, EpisodeRequest, run_episodes
from robust_options.eval.stats import iqm_interval, wilson_interval

__all__ = [
    "DEFAULT_TASK_LENGTHS",
    "PAPER_PANELS",
    "EnvPool",
    "EpisodeOutcome",
    "EpisodeRequest",
    "EvaluationResult",
    "ExhaustiveAdversary",
    "MCTSAdversary",
    "MCTSNode",
    "MCTSSearchResult",
    "MCTSTreeWalk",
    "RandomAdversary",
    "RobustEvalCallback",
    "count_tasks",
    "default_evaluation_episodes",
    "default_mcts_simulations",
    "default_task_length",
    "enumerate_tasks",
    "evaluate",
    "iqm_interval",
    "learning_curves",
    "load_eval_csv",
    "plot_learning_curves",
    "run_episodes",
    "wilson_interval",
]

_LAZY = {
    "RobustEvalCallback": "callbacks",
    "PAPER_PANELS": "plots",
    "learning_curves": "plots",
    "load_eval_csv": "plots",
    "plot_learning_curves": "plots",
}

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)
