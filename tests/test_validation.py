"""The shared argument checks (robust_options._validation): one rule, one message, one error type per mistake."""

from __future__ import annotations

import numpy as np
import pytest

from robust_options import _validation as check


def test_a_wrong_type_is_a_type_error_that_callers_catching_value_error_still_catch():
    with pytest.raises(TypeError, match=r"n_episodes must be a positive integer, got '3' of type str"):
        check.positive_int("3", "n_episodes")
    with pytest.raises(check.ArgumentTypeError) as error:
        check.positive_int(True, "n_episodes")
    assert isinstance(error.value, TypeError) and isinstance(error.value, ValueError)
    with pytest.raises(ValueError, match=r"n_episodes must be a positive integer, got 0$"):
        check.positive_int(0, "n_episodes")
    with pytest.raises(check.ArgumentTypeError):
        check.real("0.5", "tau")


def test_integer_rules_keep_their_bounds():
    assert check.positive_int(np.int64(4), "steps") == 4 and type(check.positive_int(np.int64(4), "steps")) is int
    assert check.positive_int(None, "threads", allow_none=True) is None
    assert check.non_negative_int(0, "learning_starts") == 0
    with pytest.raises(ValueError, match=r"learning_starts must be a non-negative integer, got -1"):
        check.non_negative_int(-1, "learning_starts")
    with pytest.raises(ValueError, match=r"render_size must be an integer >= 64, got 63"):
        check.positive_int(63, "render_size", minimum=64)
    assert check.seed(2**32 - 1) == 2**32 - 1
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*32\) or None, got 4294967296"):
        check.seed(2**32, allow_none=True)
    assert check.subtask_index(np.int32(2), "subtask", 3) == 2
    with pytest.raises(ValueError, match=r"subtask must be an integer subtask index in \[0, 3\), got 3 \(out "):
        check.subtask_index(3, "subtask", 3)
    with pytest.raises(TypeError, match="a subtask name or an integer subtask index"):
        check.subtask_index(1.0, "initial_subtask", 3, names=True)


@pytest.mark.parametrize(
    ("call", "accepted", "refused"),
    [
        (lambda v: check.probability(v, "mix"), [0, 0.5, 1], [-0.1, 1.1, float("nan")]),
        (lambda v: check.probability(v, "tau", open_low=True), [1e-9, 1], [0, 1.5]),
        (lambda v: check.probability(v, "slip", open_high=True), [0, 0.99], [1, -1]),
        (lambda v: check.discount(v), [0.5, 0.999], [0, 1, float("nan")]),
        (lambda v: check.non_negative(v, "c"), [0, 2.5], [-1e-9, float("inf")]),
        (lambda v: check.positive(v, "tol"), [1e-12, 3], [0, float("inf"), -1]),
        (lambda v: check.finite_real(v, "completion_bonus"), [-5, 0, 7.5], [float("nan"), float("-inf")]),
    ],
)
def test_real_rules_accept_their_interval_and_refuse_outside_it(call, accepted, refused):
    for value in accepted:
        assert call(value) == float(value)
    for value in refused:
        with pytest.raises(ValueError, match=r"must be a (finite )?number"):
            call(value)
    with pytest.raises(TypeError):
        call(True)


def test_layer_sizes():
    assert check.layer_sizes((64, np.int64(32)), "net_arch") == [64, 32]
    assert check.layer_sizes([], "net_arch") == []
    with pytest.raises(ValueError, match=r"net_arch must be a non-empty list of positive layer sizes, got \[\]"):
        check.layer_sizes([], "net_arch", allow_empty=False)
    with pytest.raises(ValueError, match="net_arch must be a list of positive layer sizes"):
        check.layer_sizes([64, 0], "net_arch")
    with pytest.raises(TypeError, match="got 64 of type int"):
        check.layer_sizes(64, "net_arch")


def test_boolean_takes_python_and_numpy_bools_only():
    assert check.boolean(np.bool_(True), "normalize_advantage") is True
    assert check.boolean(False, "state_dependent_std") is False
    for wrong in (1, 0.0, "yes", None):
        with pytest.raises(TypeError, match=r"state_dependent_std must be a bool, got"):
            check.boolean(wrong, "state_dependent_std")
