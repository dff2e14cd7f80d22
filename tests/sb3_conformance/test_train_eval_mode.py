"""SB3's ``tests/test_train_eval_mode.py``, adapted to ROSAC and AROSAC.

SB3's cases all insert a ``features_extractor_class`` with batch norm and dropout; the multi-task
policy has no features extractor (inner observations go straight into the per-subtask networks),
so those exact cases cannot apply. What they check does: networks are in training mode only inside
``train()``, the target critics never, and acting leaves every module's state unchanged.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from robust_options.algos import ROSAC

from ._budget import ENV_ID, MODELS, POLICY, budget, steps


def modes(policy) -> dict[str, bool]:
    return {name: module.training for name, module in policy.named_modules()}


@pytest.mark.parametrize("model_class", MODELS)
def test_predict_with_dropout_batch_norm(model_class):
    """SB3 ``test_predict_with_dropout_batch_norm``: prediction is repeatable and changes no module state."""
    model = model_class(
        POLICY, ENV_ID, seed=1, **budget(model_class, learning_starts=0, policy_kwargs=dict(net_arch=[16, 16]))
    )
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    observation = model.get_env().reset()
    first_prediction, _ = model.predict(observation, deterministic=True)
    for _ in range(5):
        prediction, _ = model.predict(observation, deterministic=True)
        np.testing.assert_allclose(first_prediction, prediction)
    for key, value in model.policy.state_dict().items():
        assert th.equal(before[key], value), key
    assert not any(modes(model.policy).values())


def test_sac_train_with_batch_norm():
    """SB3 ``test_sac_train_with_batch_norm``'s mode contract: train mode in ``train()``, target critics in eval."""
    model = ROSAC(POLICY, ENV_ID, seed=1, **budget(ROSAC, learning_starts=0))
    seen: list[dict[str, bool]] = []
    original = model._robust_target  # what train() calls (robust_target is its public face)

    def spy(*args, **kwargs):
        seen.append(modes(model.policy))
        return original(*args, **kwargs)

    model._robust_target = spy
    assert not model.policy.critic_target.training
    model.learn(steps(ROSAC, 20))
    assert seen
    for mode in seen:
        assert mode["actor"] and mode["critic"]
        assert not mode["critic_target"]
    assert not model.policy.critic_target.training
