"""Pictures of trained options: a rollout video of a whole task, and a still of each option's path.

:func:`record_rollout` plays one task with a policy on an env made with ``render_mode="rgb_array"``
and keeps every frame the env draws: after the reset, after every step and after every jump into
the next subtask. The env holds at each completion (an
:class:`~robust_options.envs.core.ExternalAdversary` is installed), so the frame of the final
state still shows the whole path of the option that just finished; those frames are the
:attr:`Rollout.subtask_frames`. The next subtask comes from the given ``task`` or from an
``adversary`` object (random by default), which sees what it would see inside the env.

:func:`write_video` writes the frames as ``.gif`` or ``.mp4`` with imageio (``imageio-ffmpeg``
for mp4). :func:`plot_option_paths` draws the still: one panel per subtask of the task, the env's
own frame at the subtask's end, in the style of the paper's Figure 2 (the Rooms picture), with
each option's path over its room.

Files are written atomically and an existing file is only replaced with ``overwrite=True``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from robust_options._io import atomic_path
from robust_options._validation import positive, positive_int
from robust_options.envs.core import (
    Adversary,
    AdversaryContext,
    ExternalAdversary,
    RandomAdversary,
    get_multitask_env,
    parse_task,
)

__all__ = ["STILL_FORMATS", "VIDEO_FORMATS", "Rollout", "plot_option_paths", "record_rollout", "write_video"]

VIDEO_FORMATS = (".gif", ".mp4")
STILL_FORMATS = (".png", ".pdf", ".svg")


@dataclass
class Rollout:
    """One recorded task.

    Attributes:
        frames: every frame, in order (``(H, W, 3)`` uint8).
        subtask_frames: per subtask attempted, the frame at its end (its option's whole path).
        subtasks: the names of the subtasks attempted, in order.
        task: the task asked for (names), or ``None`` when an adversary picked the subtasks.
        success: the whole task was completed.
        subtasks_completed: how many of them were completed.
        steps: env steps taken.
        fps: the env's ``render_fps``.
        env_id: the env's id, where known.
    """

    frames: list[np.ndarray] = field(default_factory=list)
    subtask_frames: list[np.ndarray] = field(default_factory=list)
    subtasks: list[str] = field(default_factory=list)
    task: list[str] | None = None
    success: bool = False
    subtasks_completed: int = 0
    steps: int = 0
    fps: int = 10
    env_id: str | None = None


def _make_env(env: str | gym.Env | Callable[[], gym.Env], env_kwargs: Mapping[str, Any] | None) -> gym.Env:
    if isinstance(env, str):
        return gym.make(env, render_mode="rgb_array", disable_env_checker=True, **dict(env_kwargs or {}))
    if env_kwargs:
        raise ValueError("env_kwargs can only be given with an env id")
    made = env() if callable(env) and not isinstance(env, gym.Env) else env
    if not isinstance(made, gym.Env):
        raise TypeError(f"env must be an env id, a gymnasium.Env or an env factory, got {type(made).__name__}")
    if made.render_mode != "rgb_array":
        raise ValueError(f"env: recording needs render_mode='rgb_array', got {made.render_mode!r}")
    return made


def _batch(observation: Any) -> Any:
    if isinstance(observation, Mapping):
        return {key: np.asarray(value)[None] for key, value in observation.items()}
    return np.asarray(observation)[None]


def record_rollout(
    policy: Any,
    env: str | gym.Env | Callable[[], gym.Env],
    task: Sequence[int | str] | None = None,
    *,
    adversary: Adversary | None = None,
    length: int | None = None,
    seed: int = 0,
    deterministic: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
    max_steps: int = 100_000,
) -> Rollout:
    """Play one task with ``policy`` and record the env's frames.

    Args:
        policy: anything with ``predict(batch, deterministic=...) -> (actions, state)`` on a batch of
            the env's Dict observations (an SB3 model).
        env: an env id (made with ``render_mode="rgb_array"``), an env instance in that render
            mode, or a factory of one.
        task: the subtasks to follow (names or indices). Without it, ``adversary`` picks each next
            subtask (default uniform random) for ``length`` subtasks.
        adversary: an adversary object (``choose(context)``), only without ``task``.
        length: subtasks per task without ``task`` (required then).
        seed: the reset seed (start state, random choices).
        deterministic: passed to ``predict``.
        env_kwargs: constructor kwargs with an env id.
        max_steps: a safety cap on env steps (the env's own time limits end every episode).
    """
    if task is not None and (adversary is not None or length is not None):
        raise ValueError("give either task, or adversary and length, not both")
    if task is None:
        if length is None:
            raise ValueError("length is required without a task")
        positive_int(length, "length")
    chooser: Adversary = RandomAdversary() if adversary is None else adversary
    if task is None and not callable(getattr(chooser, "choose", None)):
        raise TypeError(f"adversary must have a choose(context) method, got {type(adversary).__name__}")
    made = _make_env(env, env_kwargs)
    multitask = get_multitask_env(made)
    indices: tuple[int, ...] | None = None
    options: dict[str, Any] = {"max_subtasks": length}
    if task is not None:
        try:
            indices = tuple(parse_task(task, multitask.subtasks, multitask.successors))
        except (TypeError, ValueError):
            if made is not env:
                made.close()
            raise
        options = {"max_subtasks": len(indices), "initial_subtask": indices[0]}
    previous = multitask.adversary
    multitask.set_adversary(ExternalAdversary())  # hold at each completion: its frame shows the whole path
    spec = getattr(made, "spec", None)
    rollout = Rollout(
        fps=int(made.metadata.get("render_fps") or 10),
        env_id=None if spec is None else spec.id,
        task=None if indices is None else [multitask.subtasks[i] for i in indices],
    )
    try:
        observation, _ = made.reset(seed=int(seed), options=options)
        rollout.subtasks.append(multitask.subtasks[multitask.current_subtask])
        rollout.frames.append(np.asarray(made.render()))
        while rollout.steps < max_steps:
            actions, _ = policy.predict(_batch(observation), deterministic=deterministic)
            observation, _, terminated, truncated, info = made.step(np.asarray(actions)[0])
            rollout.steps += 1
            rollout.subtasks_completed = int(info["subtasks_completed"])
            frame = np.asarray(made.render())
            rollout.frames.append(frame)
            if info.get("subtask_completed") or terminated or truncated:
                rollout.subtask_frames.append(frame)
            if terminated or truncated:
                rollout.success = bool(info.get("is_success", False))
                break
            if multitask.awaiting_adversary:
                if indices is not None:
                    choice = indices[len(rollout.subtasks)]
                else:
                    choice = int(
                        chooser.choose(
                            AdversaryContext(
                                completed_subtask=int(info["completed_subtask"]),
                                allowed=np.asarray(info["allowed_next_subtasks"], dtype=bool),
                                candidate_observations=info["candidate_observations"],
                                history=tuple(multitask.history),
                                np_random=multitask.np_random,
                            )
                        )
                    )
                observation, _ = multitask.choose_next_subtask(choice)
                rollout.subtasks.append(multitask.subtasks[multitask.current_subtask])
                rollout.frames.append(np.asarray(made.render()))
    finally:
        multitask.set_adversary(previous)
        if made is not env:
            made.close()
    return rollout


def _check_out(out: str | Path, formats: Sequence[str], overwrite: bool) -> Path:
    out = Path(out)
    if out.suffix.lower() not in formats:
        raise ValueError(f"out must end in one of {tuple(formats)}, got {out.name!r}")
    if out.is_dir():
        raise ValueError(f"out: {out} is a directory")
    if out.exists() and not overwrite:
        raise ValueError(f"out: {out} exists; pass overwrite=True to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def _atomic(out: Path, write: Callable[[Path], None]) -> Path:
    with atomic_path(out) as temporary:
        write(temporary)
    return out


def write_video(frames: Sequence[np.ndarray], out: str | Path, *, fps: float = 10, overwrite: bool = False) -> Path:
    """Write ``frames`` as a ``.gif`` or ``.mp4`` (imageio; mp4 needs ``imageio-ffmpeg``); return the path."""
    try:
        import imageio.v3 as iio
    except ImportError as error:
        raise ImportError("writing videos needs imageio: pip install 'robust-options[video]'") from error

    out = _check_out(out, VIDEO_FORMATS, overwrite)
    if len(frames) == 0:
        raise ValueError("frames must hold at least one frame")
    positive(fps, "fps")
    stack = np.stack([np.asarray(frame, dtype=np.uint8) for frame in frames])
    if stack.ndim != 4 or stack.shape[-1] != 3:
        raise ValueError(f"frames must be (H, W, 3) images, got shape {stack.shape[1:]}")

    def write(path: Path) -> None:
        if out.suffix.lower() == ".gif":
            iio.imwrite(path, stack, extension=".gif", duration=1000.0 / fps, loop=0)
        else:  # libx264 needs even sizes: pad to a multiple of 2 rather than 16
            iio.imwrite(path, stack, extension=".mp4", fps=fps, macro_block_size=2)

    return _atomic(out, write)


def plot_option_paths(
    rollout: Rollout, out: str | Path, *, title: str | None = None, dpi: int = 150, overwrite: bool = False
) -> Path:
    """Draw one panel per subtask of ``rollout``: the env's frame at its end, with its option's path."""
    from matplotlib.figure import Figure

    out = _check_out(out, STILL_FORMATS, overwrite)
    panels = rollout.subtask_frames
    if not panels:
        raise ValueError("rollout has no subtask frames (record it with record_rollout)")
    columns = min(len(panels), 5)
    rows = -(-len(panels) // columns)
    height, width = panels[0].shape[:2]
    figure = Figure(figsize=(2.6 * columns, 2.6 * rows * height / width + 0.5), layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    for index, axis in enumerate(axes):
        axis.set_axis_off()
        if index >= len(panels):
            continue
        axis.imshow(panels[index])
        done = index < rollout.subtasks_completed
        axis.set_title(f"{index + 1}. {rollout.subtasks[index]}" + ("" if done else " (failed)"), fontsize=9)
    planned = rollout.task or rollout.subtasks
    outcome = "completed" if rollout.success else f"{rollout.subtasks_completed} of {len(planned)} done"
    figure.suptitle(title or f"{rollout.env_id or 'env'}: {' -> '.join(planned)} ({outcome})", fontsize=10)
    return _atomic(out, lambda path: figure.savefig(path, dpi=dpi, format=out.suffix[1:].lower()))
