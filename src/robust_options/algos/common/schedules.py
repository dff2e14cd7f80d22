"""Learning-rate schedules written as data, so that a spec, ``--set``, an env's default table and
``run.json`` can hold them (and a resume compare them).

* ``{"schedule": "linear", "start": a, "end": b, "end_fraction": f}`` is SB3's ``LinearSchedule(a,
  b, f)``: ``a`` at the start of ``learn``, then linearly to ``b`` at the fraction ``f`` of its env
  steps, and ``b`` after. Like every SB3 schedule it follows the progress of one ``learn`` call (its
  ``total_timesteps``; a resumed run continues the same progress), so the same data gives a
  different schedule in env steps for a different budget.
* ``{"schedule": "after_completions", "start": a, "end": b, "completions": m, "decay_steps": d}``
  (:class:`CompletionGatedSchedule`, ROSAC only) is written in env steps: ``a`` until every option
  has completed its subtask ``m`` times in training, then linearly to ``b`` over ``d`` env steps,
  and ``b`` after. The step size stays high while an option has not found its exit yet (the
  never-learning seeds of the stability study, docs/rosac.md) and comes down once every option has;
  with ``m = 0`` it is a decay over the first ``d`` env steps whatever the ``learn`` budget.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from robust_options._validation import non_negative_int, positive, positive_int, probability

__all__ = ["GATED_SCHEDULE_KEYS", "SCHEDULE_KEYS", "CompletionGatedSchedule", "schedule_from_data"]

#: The keys of a linear schedule (over one ``learn`` call's progress) written as data.
SCHEDULE_KEYS = ("schedule", "start", "end", "end_fraction")
#: The keys of a completion-gated schedule (in env steps) written as data.
GATED_SCHEDULE_KEYS = ("schedule", "start", "end", "completions", "decay_steps")


class CompletionGatedSchedule:
    """A learning rate in env steps that starts to decay once every option has completed ``completions`` times.

    SB3 calls a schedule with the progress remaining of ``learn``; this one ignores it and follows
    what its algorithm reports through :meth:`observe` (ROSAC does before each round of updates):
    the env step and each option's completions so far. Its state (the step the decay started)
    pickles with the model, so a resumed run continues the same schedule.
    """

    def __init__(
        self, start: float, end: float, completions: int, decay_steps: int, *, name: str = "learning_rate"
    ) -> None:
        self.start = positive(start, f"{name} start")
        self.end = positive(end, f"{name} end")
        self.completions = non_negative_int(completions, f"{name} completions")
        self.decay_steps = positive_int(decay_steps, f"{name} decay_steps")
        self.decay_started_at: int | None = None  # the env step every option reached ``completions``
        self.num_timesteps: int | None = None  # the last env step observed

    def observe(self, num_timesteps: int, completion_counts: Iterable[int]) -> None:
        """Record the env step and each option's training completions; start the decay when all reach the gate."""
        self.num_timesteps = int(num_timesteps)
        if self.decay_started_at is None and min(completion_counts) >= self.completions:
            self.decay_started_at = self.num_timesteps

    def value_at(self, num_timesteps: int) -> float:
        """The learning rate at env step ``num_timesteps`` given the decay's start so far."""
        if self.decay_started_at is None:
            return self.start
        fraction = min(max(num_timesteps - self.decay_started_at, 0) / self.decay_steps, 1.0)
        return self.start + fraction * (self.end - self.start)

    def __call__(self, progress_remaining: float) -> float:
        if self.num_timesteps is None:
            if progress_remaining < 1.0:  # an algorithm that never reports completions is training with it
                raise TypeError(
                    "learning_rate {'schedule': 'after_completions', ...} needs an algorithm that reports its "
                    "options' completions (ROSAC); use {'schedule': 'linear', ...} for this one"
                )
            return self.start
        return self.value_at(self.num_timesteps)

    def to_data(self) -> dict[str, Any]:
        """The schedule written as data (:func:`schedule_from_data` builds it back, without its state)."""
        return {
            "schedule": "after_completions",
            "start": self.start,
            "end": self.end,
            "completions": self.completions,
            "decay_steps": self.decay_steps,
        }

    def __repr__(self) -> str:
        return (
            f"CompletionGatedSchedule(start={self.start}, end={self.end}, completions={self.completions}, "
            f"decay_steps={self.decay_steps}, decay_started_at={self.decay_started_at})"
        )


def schedule_from_data(value: Any, name: str = "learning_rate") -> Any:
    """``value`` as the algorithms take it: a number (or a callable) as it is, a schedule written as
    data as SB3's ``LinearSchedule`` or a :class:`CompletionGatedSchedule`; ``ValueError``/``TypeError``
    naming ``name`` and the rule otherwise."""
    if not isinstance(value, dict):
        return value
    from stable_baselines3.common.utils import LinearSchedule

    kind = value.get("schedule")
    if kind == "linear" and sorted(value) == sorted(SCHEDULE_KEYS):
        start = positive(value["start"], f"{name} start")
        end = positive(value["end"], f"{name} end")
        fraction = probability(value["end_fraction"], f"{name} end_fraction", open_low=True)
        return LinearSchedule(start, end, fraction)
    if kind == "after_completions" and sorted(value) == sorted(GATED_SCHEDULE_KEYS) and name == "learning_rate":
        return CompletionGatedSchedule(
            value["start"], value["end"], value["completions"], value["decay_steps"], name=name
        )
    gated = (
        " or {'schedule': 'after_completions', 'start': A, 'end': B, 'completions': M, 'decay_steps': D}"
        if name == "learning_rate"
        else ""
    )
    raise ValueError(
        f"{name} as a schedule must be {{'schedule': 'linear', 'start': A, 'end': B, 'end_fraction': F}}{gated}, "
        f"got {value!r}"
    )
