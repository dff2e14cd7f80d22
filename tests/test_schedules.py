"""Learning-rate schedules written as data (robust_options.algos.common.schedules): SB3's linear
schedule over ``learn``'s progress, and ROSAC's completion-gated schedule in env steps."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from robust_options.algos import ROSAC
from robust_options.algos.common.schedules import CompletionGatedSchedule, schedule_from_data

GATED = {"schedule": "after_completions", "start": 1e-2, "end": 1e-3, "completions": 5, "decay_steps": 1000}


def test_the_gated_schedule_holds_its_start_until_every_option_reaches_the_gate_then_decays_in_env_steps():
    schedule = schedule_from_data(GATED)
    assert isinstance(schedule, CompletionGatedSchedule) and schedule(1.0) == 1e-2
    schedule.observe(400, [9, 4, 7])  # one option short of the gate: no decay, whatever learn's progress
    assert schedule.decay_started_at is None and schedule(0.1) == 1e-2
    schedule.observe(600, [9, 5, 7])
    assert schedule.decay_started_at == 600 and schedule(0.9) == pytest.approx(1e-2)
    # Hand-computed: a quarter, half and all of the 1,000 decay steps after 600.
    for step, expected in [(850, 7.75e-3), (1100, 5.5e-3), (1600, 1e-3), (50_000, 1e-3)]:
        schedule.observe(step, [0, 0, 0])  # once open, the gate stays open
        assert schedule(0.5) == pytest.approx(expected)
    assert schedule.decay_started_at == 600


def test_a_gate_of_zero_completions_is_a_decay_over_the_first_env_steps_whatever_the_budget():
    schedule = schedule_from_data({**GATED, "completions": 0, "decay_steps": 200})
    schedule.observe(0, [0, 0])
    assert [schedule.value_at(s) for s in (0, 100, 200, 10**6)] == pytest.approx([1e-2, 5.5e-3, 1e-3, 1e-3])


def test_the_gated_schedule_round_trips_as_data():
    assert schedule_from_data(GATED).to_data() == GATED


@pytest.mark.parametrize(
    "value, message",
    [
        ({**GATED, "completions": -1}, "learning_rate completions must be"),
        ({**GATED, "completions": 2.5}, "learning_rate completions must be"),
        ({**GATED, "decay_steps": 0}, "learning_rate decay_steps must be"),
        ({**GATED, "start": 0.0}, "learning_rate start must be a finite number > 0"),
        ({k: v for k, v in GATED.items() if k != "decay_steps"}, "as a schedule must be"),
        ({**GATED, "end_fraction": 0.5}, "as a schedule must be"),
    ],
)
def test_a_malformed_gated_schedule_is_refused_naming_the_rule(value, message):
    with pytest.raises((ValueError, TypeError), match=message):
        schedule_from_data(value)


def test_the_entropy_weight_takes_no_gated_schedule():
    with pytest.raises(ValueError, match=r"ent_coef as a schedule must be .*'linear'"):
        ROSAC("MultiTaskPolicy", "RobustRooms-v0", ent_coef=GATED)


def test_an_algorithm_that_reports_no_completions_fails_loudly_instead_of_holding_the_start():
    schedule = schedule_from_data(GATED)
    with pytest.raises(TypeError, match="reports its options' completions"):
        schedule(0.5)


class CompleteAll(BaseCallback):
    """Credits every option with ``count`` completions at env step ``at`` (as its rollouts would)."""

    def __init__(self, at: int, count: int) -> None:
        super().__init__()
        self.at, self.count = at, count

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at:
            self.model._completion_counts[:] = np.maximum(self.model._completion_counts, self.count)
        return True


def test_rosac_opens_the_gate_at_the_step_its_options_reach_it_and_its_optimisers_follow(tmp_path):
    data = {**GATED, "completions": 10**6, "decay_steps": 100}
    model = ROSAC(
        "MultiTaskPolicy",
        "RobustRooms-v0",
        learning_rate=data,
        learning_starts=50,
        batch_size=16,
        seed=0,
        policy_kwargs=dict(net_arch=[16, 16]),
    )
    assert model.learning_rate is not schedule_from_data(data)
    model.learn(300, callback=CompleteAll(at=120, count=10**6))
    schedule = model.learning_rate
    # The step's train() sees the counts the step's rollout left: the gate opens at 120.
    assert schedule.decay_started_at == 120 and schedule.num_timesteps == 300
    for optimizer in (model.actor.optimizer, model.critic.optimizer):
        assert optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    model.save(tmp_path / "model.zip")
    loaded = ROSAC.load(tmp_path / "model.zip")
    assert loaded.learning_rate.decay_started_at == 120
    np.testing.assert_array_equal(loaded._completion_counts, model._completion_counts)


def test_two_models_given_one_gated_schedule_keep_states_of_their_own():
    schedule = schedule_from_data(GATED)
    first, second = (
        ROSAC("MultiTaskPolicy", "RobustRooms-v0", learning_rate=schedule, learning_starts=10, batch_size=8)
        for _ in range(2)
    )
    first.learning_rate.observe(100, [5, 5, 5])
    assert second.learning_rate.decay_started_at is None and schedule.decay_started_at is None
