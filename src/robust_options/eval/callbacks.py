"""Periodic robust evaluation during training, as a Stable-Baselines3 callback.

:class:`RobustEvalCallback` evaluates the model being trained every ``eval_freq`` environment
steps against the chosen adversaries (:func:`~robust_options.eval.evaluate`) and appends one row per
evaluation to a CSV file and to the model's SB3 logger. That CSV is what
:mod:`robust_options.eval.plots` draws learning curves from. With ``best_model_save_path`` it
also keeps the most robust model seen, as SB3's ``EvalCallback(best_model_save_path=...)`` keeps
the best-scoring one: ``best_model.zip``, chosen by :func:`worst_case_score` (the lowest success
rate over the evaluated adversaries; the worst task's for the exhaustive one), with
``best_model.json`` saying at which step, with what score and why.

Environment steps are counted the same way for every method: ``model.num_timesteps``, the
environment transitions used for training. Evaluation runs on its own env copies, so its steps are
never counted, and it draws no numbers from the training random generators (deterministic actions
use none; stochastic ones run under a forked, seeded torch generator), so the learning curve is
the same with or without the callback.

A model whose callbacks run after its networks were trained on later steps (AROSAC, DAGGER and
NAIVE replay an iteration's steps once it has finished) says so with ``trained_timesteps``, the env
steps its current networks learnt from: an evaluation that falls due earlier waits for that step and
is stamped with it, so a curve never shows networks at fewer steps than they were trained on, and
one that falls due twice in an iteration is made once.

The callback relies on the model for three things only: ``num_timesteps``, ``predict`` and, where
present, ``logger`` (and ``trained_timesteps``, above). An algorithm that is not an SB3
``BaseAlgorithm`` can drive it the SB3 way:
``callback.init_callback(model)``, ``callback.on_training_start(locals(), globals())`` (optional),
``callback.on_step()`` after every environment step, ``callback.on_training_end()``.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback

from robust_options._io import save_model_atomic, write_csv_atomic, write_json_atomic
from robust_options._validation import positive_int
from robust_options.envs.core import Adversary
from robust_options.eval.adversaries import ExhaustiveAdversary, MCTSAdversary
from robust_options.eval.evaluate import (
    EvaluationResult,
    default_evaluation_episodes,
    default_task_length,
    evaluate,
)
from robust_options.eval.rollouts import EnvPool

__all__ = ["RobustEvalCallback", "worst_case_score"]

BEST_MODEL = "best_model.zip"
BEST_MODEL_RECORD = "best_model.json"


def worst_case_score(row: Mapping[str, Any]) -> tuple[float, str]:
    """The worst case of an evaluation row and the adversary that set it: ``(success rate, prefix)``.

    Each adversary's column ``<prefix>_success_rate`` counts, or, where the row has one,
    ``<prefix>_worst_task_success_rate`` (the exhaustive adversary's worst task); the score is the
    lowest of them.
    """
    scores = {}
    for key, value in row.items():
        if key.endswith("_success_rate") and not key.endswith("_worst_task_success_rate"):
            prefix = key.removesuffix("_success_rate")
            scores[prefix] = float(row.get(f"{prefix}_worst_task_success_rate", value))
    if not scores:
        raise ValueError(f"row: no <adversary>_success_rate column in {sorted(row)}")
    prefix = min(scores, key=lambda name: scores[name])
    return scores[prefix], prefix


class RobustEvalCallback(BaseCallback):
    """Every ``eval_freq`` env steps, evaluate against adversaries; append a row to a CSV and the logger.

    Args:
        eval_env: the evaluation env: an env id, a multi-task env instance (deep-copied), a factory
            or an :class:`~robust_options.eval.EnvPool`. Never the training env itself.
        eval_freq: evaluate each time ``model.num_timesteps`` reaches a multiple of this.
        length: subtasks per evaluation task (default: the paper's for the env, 5 for Rooms).
        adversaries: names (``"random"``, ``"mcts"``, ``"exhaustive"``) or adversary objects; a
            mapping gives each its column prefix. Default: random and MCTS, as in the paper.
        n_episodes: episodes per evaluation (per task for exhaustive). ``None``: the env's
            (:func:`~robust_options.eval.default_evaluation_episodes`: the paper's 100 on Rooms and
            F1/10th, fewer on the MuJoCo envs).
        seed: evaluation seed, the same at every evaluation (common random numbers across the
            learning curve).
        csv_path: the CSV file (``None``: no file, rows are kept in :attr:`rows` only).
        deterministic: deterministic actions (the default) or sampled ones.
        env_kwargs: constructor kwargs when ``eval_env`` is an id.
        adversary_kwargs: per adversary name, its constructor kwargs, e.g.
            ``{"mcts": {"n_simulations": 1000}}``. MCTS without ``n_simulations`` searches with the
            env's budget (:func:`~robust_options.eval.default_mcts_simulations`: 1000 on Rooms).
        batch_size: env copies stepped in lockstep.
        evaluate_at_start: also evaluate when training starts (a row at the starting step).
        evaluate_at_end: also evaluate when training ends, unless a row at that step exists.
        append: append to an existing CSV (its header must match) instead of starting it afresh.
        progress_bar: show the evaluation's progress bars.
        best_model_save_path: a folder: after each evaluation whose :func:`worst_case_score` beats
            every earlier one, the model is saved there as ``best_model.zip`` (ties keep the earlier
            model) and ``best_model.json`` records its step, score and row. ``None``: nothing kept.
        verbose: 1 prints a line per evaluation.

    Attributes:
        rows: every row written, as dicts (also the CSV's content).
        best: the record of the best model so far (``best_model.json``'s content), or ``None``.
        wall_time_offset: seconds added to ``wall_time_s`` (a resumed run's earlier training time).
        results: ``(num_timesteps, {prefix: EvaluationResult})`` per evaluation.
    """

    def __init__(
        self,
        eval_env: str | gym.Env | Callable[[], gym.Env] | EnvPool,
        *,
        eval_freq: int,
        length: int | None = None,
        adversaries: Sequence[str | Adversary] | Mapping[str, str | Adversary] = ("random", "mcts"),
        n_episodes: int | None = None,
        seed: int = 0,
        csv_path: str | Path | None = None,
        deterministic: bool = True,
        env_kwargs: Mapping[str, Any] | None = None,
        adversary_kwargs: Mapping[str, Mapping[str, Any]] | None = None,
        batch_size: int = 128,
        evaluate_at_start: bool = False,
        evaluate_at_end: bool = True,
        append: bool = False,
        progress_bar: bool = False,
        best_model_save_path: str | Path | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)
        positive_int(eval_freq, "eval_freq")  # env steps
        positive_int(n_episodes, "n_episodes", allow_none=True)
        self.eval_freq = eval_freq
        self.seed = int(seed)
        self.deterministic = bool(deterministic)
        self.batch_size = int(batch_size)
        self.evaluate_at_start = bool(evaluate_at_start)
        self.evaluate_at_end = bool(evaluate_at_end)
        self.progress_bar = bool(progress_bar)
        self.csv_path = None if csv_path is None else Path(csv_path)
        self.append = bool(append)
        self.adversary_kwargs = {str(k).lower(): dict(v) for k, v in (adversary_kwargs or {}).items()}
        self.adversaries = self._named_adversaries(adversaries)
        self.pool = EnvPool.from_env(eval_env, env_kwargs=env_kwargs)
        if length is None:
            length = default_task_length(self.pool.env_id)
        positive_int(length, "length")
        self.length = length
        #: the episodes of each evaluation: ``n_episodes``, or the env's where it was left out.
        self.n_episodes = default_evaluation_episodes(self.pool.env_id) if n_episodes is None else n_episodes
        self.rows: list[dict[str, Any]] = []
        self.results: list[tuple[int, dict[str, EvaluationResult]]] = []
        self._next_evaluation = eval_freq
        self._training_started = time.perf_counter()
        self._header: list[str] | None = None
        self.wall_time_offset = 0.0  # seconds trained before this learn() call (a resumed run)
        self.best_model_save_path = None if best_model_save_path is None else Path(best_model_save_path)
        self.best: dict[str, Any] | None = None

    def _named_adversaries(self, adversaries: Any) -> dict[str, str | Adversary]:
        if isinstance(adversaries, (str, Adversary, MCTSAdversary, ExhaustiveAdversary)):
            adversaries = [adversaries]
        if isinstance(adversaries, Mapping):
            named = {str(prefix): adversary for prefix, adversary in adversaries.items()}
        else:
            named = {}
            for adversary in adversaries:
                prefix = adversary.lower() if isinstance(adversary, str) else _prefix_of(adversary)
                if prefix in named:
                    raise ValueError(f"adversaries: two adversaries share the column prefix {prefix!r}; give a mapping")
                named[prefix] = adversary
        if not named:
            raise ValueError("adversaries must name at least one adversary")
        for prefix, adversary in named.items():
            if isinstance(adversary, str) and adversary.lower() not in ("random", "mcts", "exhaustive"):
                raise ValueError(
                    f"adversaries[{prefix!r}]: unknown adversary {adversary!r}; choose random, mcts or exhaustive"
                )
        unused = set(self.adversary_kwargs) - {a.lower() for a in named.values() if isinstance(a, str)}
        if unused:
            raise ValueError(f"adversary_kwargs: no adversary named {sorted(unused)} is evaluated")
        return named

    # ------------------------------------------------------------------ SB3 hooks
    def init_callback(self, model: Any) -> None:
        """Attach to ``model`` (anything with ``num_timesteps`` and ``predict``)."""
        for attribute in ("num_timesteps", "predict"):
            if not hasattr(model, attribute):
                raise TypeError(f"RobustEvalCallback needs a model with {attribute!r}, got {type(model).__name__}")
        super().init_callback(model)

    def _init_callback(self) -> None:
        self._training_started = time.perf_counter()
        self.num_timesteps = int(self.model.num_timesteps)
        self._next_evaluation = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        if self.csv_path is not None:
            self.csv_path.parent.mkdir(parents=True, exist_ok=True)
            if not self.append and self.csv_path.exists():
                self.csv_path.unlink()

    def _on_training_start(self) -> None:
        if self.evaluate_at_start and not self._has_row_at(self.num_timesteps):
            self.evaluate_now()

    def _on_step(self) -> bool:
        trained = int(getattr(self.model, "trained_timesteps", 0))
        if self.num_timesteps >= max(self._next_evaluation, trained):
            self.evaluate_now()
        return True

    def _on_training_end(self) -> None:
        self.num_timesteps = int(self.model.num_timesteps)
        if self.evaluate_at_end and not self._has_row_at(self.num_timesteps):
            self.evaluate_now()

    # ------------------------------------------------------------------ evaluation
    def _has_row_at(self, timesteps: int) -> bool:
        return bool(self.rows) and self.rows[-1]["timesteps"] == timesteps

    def evaluate_now(self) -> dict[str, Any]:
        """Evaluate the model now, write the row and return it."""
        timesteps = int(self.model.num_timesteps)
        started = time.perf_counter()
        results: dict[str, EvaluationResult] = {}
        elapsed = started - self._training_started + self.wall_time_offset
        row: dict[str, Any] = {"timesteps": timesteps, "wall_time_s": round(elapsed, 3)}
        for prefix, adversary in self.adversaries.items():
            kwargs = self.adversary_kwargs.get(adversary.lower()) if isinstance(adversary, str) else None
            result = evaluate(
                self.model,
                self.pool,
                adversary,
                length=self.length,
                n_episodes=self.n_episodes,
                seed=self.seed,
                deterministic=self.deterministic,
                adversary_kwargs=kwargs,
                batch_size=self.batch_size,
                progress_bar=self.progress_bar,
            )
            results[prefix] = result
            row[f"{prefix}_success_rate"] = result.success_rate
            row[f"{prefix}_success_low"] = result.success_interval[0]
            row[f"{prefix}_success_high"] = result.success_interval[1]
            row[f"{prefix}_mean_subtasks_completed"] = result.mean_subtasks_completed
            row[f"{prefix}_env_steps"] = result.env_steps
            if result.worst_task is not None:
                row[f"{prefix}_worst_task"] = "-".join(result.worst_task)
                row[f"{prefix}_worst_task_success_rate"] = result.worst_task_success_rate
        row["eval_time_s"] = round(time.perf_counter() - started, 3)
        self.rows.append(row)
        self.results.append((timesteps, results))
        self._next_evaluation = (timesteps // self.eval_freq + 1) * self.eval_freq
        self._write_csv(row)
        self._keep_if_best(row)
        self._record(row)
        if self.verbose >= 1:
            summary = ", ".join(
                f"{p}: {r.success_rate:.3f} ({r.mean_subtasks_completed:.2f} subtasks)" for p, r in results.items()
            )
            print(f"Robust evaluation at {timesteps} steps: {summary}")
        return row

    def _write_csv(self, row: dict[str, Any]) -> None:
        if self.csv_path is None:
            return
        existing: list[list[str]] = []
        if self.csv_path.exists() and self.csv_path.stat().st_size > 0:
            with self.csv_path.open(newline="") as handle:
                existing = list(csv.reader(handle))
        if existing and self._header is None:
            self._header = existing[0]
        if self._header is None:
            self._header = list(row)
        if list(row) != self._header:
            raise ValueError(
                f"{self.csv_path}: the CSV's columns {self._header} differ from this evaluation's {list(row)}"
            )
        # The whole file is rewritten and renamed into place: a kill leaves the previous rows intact.
        write_csv_atomic(self.csv_path, [*(existing or [self._header]), [row[key] for key in self._header]])

    def _candidate(self, row: dict[str, Any], index: int) -> dict[str, Any]:
        """The best-model record ``row`` (the ``index``-th evaluation) would have."""
        score, adversary = worst_case_score(row)
        return {
            "timesteps": int(row["timesteps"]),
            "score": score,
            "adversary": adversary,
            "evaluation": index,
            "selection_seed": self.seed,
            "row": dict(row),
        }

    def _beats_best(self, record: dict[str, Any]) -> bool:
        return self.best is None or record["score"] > self.best["score"]

    def _keep_if_best(self, row: dict[str, Any]) -> None:
        """Save the model as ``best_model.zip`` if ``row``'s worst case beats the best so far."""
        if self.best_model_save_path is None:
            return
        record = self._candidate(row, len(self.rows) - 1)
        if not self._beats_best(record):
            return
        self.best = record
        self.best_model_save_path.mkdir(parents=True, exist_ok=True)
        save_model_atomic(self.model, self.best_model_save_path / BEST_MODEL)
        write_json_atomic(self.best_model_save_path / BEST_MODEL_RECORD, record)

    def _restore_best(self) -> None:
        """The best of the kept rows (a resumed run), as :meth:`_keep_if_best` chose it.

        The saved ``best_model.zip`` may come from a later step than the resumed one; since the
        resumed run repeats those steps exactly, it is saved again when its evaluation comes.
        """
        self.best = None
        for index, row in enumerate(self.rows):
            record = self._candidate(row, index)
            if self._beats_best(record):
                self.best = record

    def keep_rows_until(self, timesteps: int) -> list[dict[str, Any]]:
        """Resume from ``timesteps``: keep the CSV's rows up to it (dropping later ones), load them into :attr:`rows`.

        A run resumed from a checkpoint at ``timesteps`` evaluates again at the later steps, so
        their rows, written before the interruption, would otherwise appear twice.
        """
        if self.csv_path is None or not self.csv_path.is_file():
            return self.rows
        with self.csv_path.open(newline="") as handle:
            records = list(csv.DictReader(handle))
            header = list(records[0]) if records else None
        kept = [_typed(record) for record in records if int(float(record["timesteps"])) <= timesteps]
        if len(kept) != len(records):
            if kept:
                fields = header or list(kept[0])
                write_csv_atomic(
                    self.csv_path, [fields, *([record[key] for key in fields] for record in records[: len(kept)])]
                )
            else:
                self.csv_path.unlink()
        self.rows = kept
        self._header = header if kept else None
        self._restore_best()
        return self.rows

    def _record(self, row: dict[str, Any]) -> None:
        logger = getattr(self.model, "logger", None)
        if logger is None or not callable(getattr(logger, "record", None)):
            return
        for key, value in row.items():
            if key != "timesteps":
                logger.record(f"eval/{key}", value)
        logger.record("time/total_timesteps", row["timesteps"])
        if callable(getattr(logger, "dump", None)):
            logger.dump(row["timesteps"])


def _typed(record: dict[str, str]) -> dict[str, Any]:
    """A CSV row back as numbers where its cells are numbers (as :meth:`RobustEvalCallback.evaluate_now` made it)."""
    row: dict[str, Any] = {}
    for key, text in record.items():
        try:
            number = float(text)
        except (TypeError, ValueError):
            row[key] = text
            continue
        row[key] = int(number) if key == "timesteps" or key.endswith("_env_steps") else number
    return row


def _prefix_of(adversary: Any) -> str:
    if isinstance(adversary, MCTSAdversary):
        return "mcts"
    if isinstance(adversary, ExhaustiveAdversary):
        return "exhaustive"
    return type(adversary).__name__.lower()
