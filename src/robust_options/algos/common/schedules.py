"""Learning-rate schedules written as data, so that a spec, ``--set``, an env's default table and
``run.json`` can hold them (and a resume compare them).

``{"schedule": "linear", "start": a, "end": b, "end_fraction": f}`` is SB3's ``LinearSchedule(a, b,
f)``: ``a`` at the start of ``learn``, then linearly to ``b`` at the fraction ``f`` of its env
steps, and ``b`` after. Like every SB3 schedule it follows the progress of one ``learn`` call (its
``total_timesteps``; a resumed run continues the same progress).
"""

from __future__ import annotations

from typing import Any

from robust_options._validation import positive, probability

__all__ = ["SCHEDULE_KEYS", "schedule_from_data"]

#: The keys of a schedule written as data.
SCHEDULE_KEYS = ("schedule", "start", "end", "end_fraction")


def schedule_from_data(value: Any, name: str = "learning_rate") -> Any:
    """``value`` as the algorithms take it: a number (or a callable) as it is, a schedule written as
    data as SB3's ``LinearSchedule``; ``ValueError``/``TypeError`` naming ``name`` and the rule otherwise."""
    if not isinstance(value, dict):
        return value
    from stable_baselines3.common.utils import LinearSchedule

    if sorted(value) != sorted(SCHEDULE_KEYS) or value["schedule"] != "linear":
        raise ValueError(
            f"{name} as a schedule must be {{'schedule': 'linear', 'start': A, 'end': B, 'end_fraction': F}}, "
            f"got {value!r}"
        )
    start = positive(value["start"], f"{name} start")
    end = positive(value["end"], f"{name} end")
    fraction = probability(value["end_fraction"], f"{name} end_fraction", open_low=True)
    return LinearSchedule(start, end, fraction)
