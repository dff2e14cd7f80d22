"""The run layer's refusals: each names the setting at fault, in its message and in ``field``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["RunConfigError", "RunFolderError"]


class _FieldError(ValueError):
    """A refusal naming the setting at fault.

    Attributes:
        field: the setting at fault: a :class:`~robust_options.runs.RunConfig` field (``"steps"``,
            ``"out"``, ``"env"``, ``"algo"``, ``"tensorboard"``), ``"resume"`` (the request itself),
            or a dotted key into one (``"hyperparameters.learning_rate"``); ``None``: none in particular.
        reason: the message without the field in front: what a caller that names the setting its
            own way (the CLI, ``--steps``) shows after that name.

    The message is ``"<field>: <reason>"`` (a dotted field by its first part: ``"hyperparameters:
    ..."``), or, ``named``, the reason alone, whose sentence names the field already (``"steps must
    be a positive integer, got 0"``).
    """

    def __init__(self, reason: str, *, field: str | None = None, named: bool = False) -> None:
        head = None if field is None or named else field.split(".")[0]
        super().__init__(reason if head is None else f"{head}: {reason}")
        self.field = field
        self.reason = reason


class RunConfigError(_FieldError):
    """A run's configuration cannot be trained (unknown env, an algorithm that cannot be built on it).

    ``field``: the setting at fault (``"env"``, ``"algo"``, ``"steps"``, ``"hyperparameters"``, or
    ``"hyperparameters.<name>"`` where one hyperparameter is); ``reason``: the message without it.
    """


class RunFolderError(_FieldError):
    """The run folder refuses the request (it holds another run, nothing to resume, ...); nothing was changed.

    ``field``: ``"out"`` (the folder), ``"resume"`` (what to resume) or ``"steps"``; ``reason``: the
    message without it. ``differences``: for a resume asked with another configuration, ``(key,
    run's, asked)`` for each differing setting, ``key`` dotted into nested records
    (``eval.adversary_kwargs.mcts.n_parallel``).
    """

    def __init__(
        self,
        reason: str,
        differences: Sequence[tuple[str, Any, Any]] = (),
        *,
        field: str | None = None,
        named: bool = False,
    ) -> None:
        super().__init__(reason, field=field, named=named)
        self.differences = list(differences)
