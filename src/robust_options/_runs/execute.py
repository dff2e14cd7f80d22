"""The execute step of a run: from here on the folder is changed. The logger, the evaluation and checkpoint
callbacks, ``learn`` with Ctrl-C handled, and the record of how it ended (``interrupted`` or ``finished``)."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat, make_output_format

from robust_options._io import save_model_atomic
from robust_options._runs.build import Built, now
from robust_options._runs.checkpoints import ResumableCheckpoint, StopRequest, restore_rng_state
from robust_options._runs.folder import RunFolder
from robust_options.eval.callbacks import BEST_MODEL, RobustEvalCallback
from robust_options.eval.rollouts import jsonable

__all__ = ["execute"]


def execute(
    built: Built, folder: RunFolder, *, callbacks: Sequence[Any], log: Callable[[str], None] | None
) -> dict[str, Any]:
    """Train ``built.model`` in ``folder`` up to ``built.config.steps``; return ``run.json``'s final contents.

    On a Ctrl-C or another ``KeyboardInterrupt``: the model is saved, ``run.json`` says
    ``interrupted`` and the interrupt is raised again (see :mod:`robust_options.runs`).
    """
    say = log or (lambda _: None)
    model, run = built.model, built.record
    if built.replaces:
        folder.clear()
    folder.remove_temporaries()  # of writes killed half way: no process writes here but this one
    start = int(model.num_timesteps)
    run.update(status="running", num_timesteps=start)
    run.setdefault("started", now())
    # At once: from here a kill leaves a run folder that --overwrite clears (or --resume continues).
    folder.write_run(run)
    stop = StopRequest()
    run["logs"] = _configure_logger(model, folder.path, built.tensorboard, built.config.verbose, start)
    _warn_of_no_updates(model, built.config.steps, run)
    eval_callback, saver = _callbacks(built, folder, stop, start, verbose=log is not None)
    if built.resumed:
        folder.drop_checkpoints_after(start)
    chain = [c for c in (eval_callback, saver) if c is not None] + list(callbacks)

    run.update(status="running", num_timesteps=start)
    run.setdefault("started", now())
    folder.write_run(run)
    started = time.perf_counter()
    if built.state is not None:
        restore_rng_state(model, built.state["rng"])  # last: loading and building drew from the generators
    _learn(built, folder, CallbackList(chain), stop, lambda: saver.elapsed_before + time.perf_counter() - started, say)
    # Training is over: a Ctrl-C from here waits for the run to be recorded finished (exit 0), so
    # it never leaves a finished training saying "running" (which a resume would train again).
    stop.requested = False
    with stop.handling_sigint():
        save_model_atomic(model, folder.path / "model.zip")
        run.update(
            status="finished",
            num_timesteps=int(model.num_timesteps),
            wall_time_s=round(saver.elapsed_before + time.perf_counter() - started, 3),
            finished=now(),
        )
        if eval_callback is not None and eval_callback.rows:
            run["final_evaluation"] = jsonable(eval_callback.rows[-1])
        best = None if eval_callback is None else eval_callback.best
        if best is not None:
            run["best_model"] = {key: best[key] for key in ("timesteps", "score", "adversary", "selection_seed")}
        folder.write_run(run)
    if stop.requested:
        say("Ctrl-C came after training had ended: the run is finished and saved")
    _report(built, folder, eval_callback, say)
    return run


def _configure_logger(model: Any, out: Path, tensorboard: bool, verbose: int, start: int) -> list[str]:
    """SB3's logger writing ``DIR/logs/progress.csv`` (``progress_from_<start>.csv`` when resumed) and tensorboard."""
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    name = "progress.csv" if start == 0 else f"progress_from_{start}.csv"
    formats = [make_output_format("stdout", str(logs))] if verbose >= 1 else []
    formats.append(CSVOutputFormat(str(logs / name)))
    if tensorboard:
        formats.append(TensorBoardOutputFormat(str(logs / "tensorboard")))
    model.set_logger(Logger(folder=str(logs), output_formats=formats))
    return ["csv", *(["tensorboard"] if tensorboard else [])]


def _warn_of_no_updates(model: Any, steps: int, run: dict[str, Any]) -> None:
    """Warn (and record in ``run``) when the run would end before its first gradient update."""
    learning_starts = getattr(model, "learning_starts", None)
    if learning_starts is None:  # AROSAC's family keeps it in config (each subtask's, in its own steps)
        learning_starts = getattr(getattr(model, "config", None), "learning_starts", None)
    if isinstance(learning_starts, (int, np.integer)) and learning_starts >= steps:
        message = (
            f"learning_starts={learning_starts} >= steps={steps}: the run collects experience but makes "
            "no gradient update (lower learning_starts with --set, or train for more steps)"
        )
        warnings.warn(message, RuntimeWarning, stacklevel=3)
        run["warnings"] = [*run.get("warnings", []), message]


def _callbacks(
    built: Built, folder: RunFolder, stop: StopRequest, start: int, *, verbose: bool
) -> tuple[RobustEvalCallback | None, ResumableCheckpoint]:
    """The periodic evaluation (``None``: none) and the checkpoint saver, a resumed run's past restored in them."""
    run, config = built.record, built.config
    eval_callback = None
    if run["eval"]["freq"] > 0:
        eval_callback = RobustEvalCallback(
            built.env_id,
            env_kwargs=config.env_kwargs,
            eval_freq=run["eval"]["freq"],
            length=run["eval"]["length"],
            adversaries=list(config.eval_adversaries),
            n_episodes=run["eval"]["episodes"],
            seed=config.eval_seed,
            csv_path=folder.path / "eval.csv",
            adversary_kwargs=run["eval"]["adversary_kwargs"],
            append=built.resumed,
            best_model_save_path=folder.path,
            verbose=1 if verbose else 0,
        )
        if built.resumed:
            eval_callback.keep_rows_until(start)
    saver = ResumableCheckpoint(
        save_freq=run["checkpoint_freq"], folder=folder.checkpoints, stop=stop, eval_callback=eval_callback, run=run
    )
    if built.state is not None:
        saver.elapsed_before = float(built.state.get("wall_time_s", 0.0))
        saver.saved.append(start)
        if eval_callback is not None:
            eval_callback.wall_time_offset = saver.elapsed_before
    return eval_callback, saver


def _learn(
    built: Built,
    folder: RunFolder,
    callback: CallbackList,
    stop: StopRequest,
    elapsed: Callable[[], float],
    say: Callable[[str], None],
) -> None:
    """``learn`` up to ``config.steps``; on a ``KeyboardInterrupt``, save the model, record ``interrupted``, raise."""
    model, run, config = built.model, built.record, built.config
    start = int(model.num_timesteps)
    try:
        with stop.handling_sigint():
            if config.steps > start:
                model.learn(
                    total_timesteps=config.steps - start,
                    callback=callback,
                    progress_bar=config.progress,
                    reset_num_timesteps=not built.resumed,
                )
    except KeyboardInterrupt:
        save_model_atomic(model, folder.path / "model.zip")
        latest = folder.latest_checkpoint()
        run.update(
            status="interrupted",
            num_timesteps=int(model.num_timesteps),
            interrupted=now(),
            wall_time_s=round(elapsed(), 3),
            latest_checkpoint=None if latest is None else latest[0],
        )
        folder.write_run(run)
        say(f"interrupted at {model.num_timesteps} steps; model saved to {folder.path / 'model.zip'}")
        say(f"continue with: robust-options train --out {folder.path} --resume")
        raise
    finally:
        built.env.close()
        if model.get_env() is not None:
            model.get_env().close()


def _report(
    built: Built, folder: RunFolder, eval_callback: RobustEvalCallback | None, say: Callable[[str], None]
) -> None:
    """The lines that say how a finished run went."""
    model, run, steps, name = built.model, built.record, built.config.steps, built.spec.name
    if model.num_timesteps > steps:
        # AROSAC and its baselines, PAIRED: a learn call ends at an iteration's end, not mid-iteration.
        say(
            f"{name} trained {model.num_timesteps} env steps, {model.num_timesteps - steps} past "
            f"--steps {steps}: it stops at the end of an iteration"
        )
    say(f"trained {name} on {built.env_id} for {model.num_timesteps} steps in {run['wall_time_s']:.1f} s")
    best = None if eval_callback is None else eval_callback.best
    if best is not None:
        assert eval_callback is not None
        say(
            f"kept {folder.path / BEST_MODEL}: the model at {best['timesteps']} steps, whose worst case "
            f"({best['score']:.3f} success against {best['adversary']}) is the best of the run's "
            f"{len(eval_callback.rows)} evaluations (evaluation seed {best['selection_seed']}); certify it on "
            f"other seeds with: robust-options evaluate {folder.path} --best"
        )
    say(f"run directory: {folder.path}")
