"""MultiTaskReplayBuffer: storage, eviction, candidate slots, balanced sampling, relabelling."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from gymnasium import spaces

from robust_options.algos.common.buffers import CompactDictReplayBuffer, CompactReplayBuffer
from robust_options.algos.rosac.buffers import MultiTaskReplayBuffer
from robust_options.envs.rooms import RoomsEnv


class NearExitRooms(RoomsEnv):
    """Starts one step from the exit, so random actions complete subtasks often."""

    def _sample_initial_state(self, subtask):
        return np.array([[-4.6, 0.5], [4.6, -0.5], [0.5, 4.6]][subtask]) + self.np_random.uniform(-0.2, 0.2, 2)


def feed(buffer: MultiTaskReplayBuffer, env: RoomsEnv, steps: int, seed: int = 0) -> list[dict]:
    """Step ``env`` with random actions, adding each step as SB3's off-policy loop does; return the rows."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows = []
    for _ in range(steps):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        next_obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        if done:
            info = {**info, "TimeLimit.truncated": truncated and not terminated}
        batched = lambda o: {k: np.asarray(v)[None] for k, v in o.items()}  # noqa: E731
        buffer.add(batched(obs), batched(next_obs), action[None], np.array([reward]), np.array([done]), [info])
        rows.append({"obs": obs, "next": next_obs, "reward": reward, "terminated": terminated, "info": info})
        obs = env.reset()[0] if done else next_obs
    return rows


def make_buffer(size: int, relabel: bool = False) -> tuple[MultiTaskReplayBuffer, RoomsEnv]:
    env = NearExitRooms(max_episode_steps=8)
    buffer = MultiTaskReplayBuffer(
        size,
        env.observation_space,
        env.action_space,
        device="cpu",
        subtask_functions=env.subtask_functions if relabel else None,
    )
    return buffer, env


def test_rows_store_the_pre_jump_next_observation_and_the_candidates_of_completions():
    buffer, env = make_buffer(500)
    rows = feed(buffer, env, 300)
    completed = [i for i, r in enumerate(rows) if r["info"]["subtask_completed"]]
    assert len(completed) > 15
    for i in completed:
        info = rows[i]["info"]
        np.testing.assert_array_equal(buffer.next_observations[i], info["completion_observation"])
        slot = buffer.slots[i]
        np.testing.assert_array_equal(buffer.candidate_observations[slot], info["candidate_observations"])
        np.testing.assert_array_equal(buffer.candidate_allowed[slot], info["allowed_next_subtasks"])
        assert not buffer.terminals[i]
    others = sorted(set(range(300)) - set(completed))
    assert all(buffer.slots[i] == -1 for i in others)
    crashes = [i for i, r in enumerate(rows) if r["info"]["crashed"]]
    assert crashes and all(buffer.terminals[i] for i in crashes)
    truncations = [i for i, r in enumerate(rows) if r["info"].get("TimeLimit.truncated")]
    assert truncations and not any(buffer.terminals[i] for i in truncations)
    assert buffer.candidate_rows_in_use() == len(completed)


def test_wrapping_evicts_rows_and_recycles_candidate_slots():
    buffer, env = make_buffer(64)
    feed(buffer, env, 1000)
    assert buffer.full and buffer.size() == 64
    live_completed = np.flatnonzero(buffer.completed)
    slots = buffer.slots[live_completed]
    assert (slots >= 0).all() and len(set(slots.tolist())) == len(slots)  # one distinct slot per live completion
    assert (buffer.slots[~buffer.completed] == -1).all()
    assert buffer.candidate_rows_in_use() == len(live_completed)
    assert len(buffer.candidate_observations) == 16  # never grew: slots were recycled
    # Each subtask's index holds exactly its rows.
    for k in range(3):
        members = set(buffer._index.rows_of(k).tolist())
        assert members == set(np.flatnonzero(buffer.subtasks == k).tolist())


def test_candidate_store_grows_and_keeps_its_contents():
    buffer, env = make_buffer(2000)
    rows = feed(buffer, env, 400)
    completed = [i for i, r in enumerate(rows) if r["info"]["subtask_completed"]]
    assert len(completed) > 16 and len(buffer.candidate_observations) >= len(completed)
    for i in completed:
        np.testing.assert_array_equal(
            buffer.candidate_observations[buffer.slots[i]], rows[i]["info"]["candidate_observations"]
        )


def test_sampling_is_balanced_and_within_each_subtask():
    buffer, env = make_buffer(500)
    feed(buffer, env, 400)
    np.random.seed(0)  # noqa: NPY002 - the buffer samples from the global generator, as SB3 does
    rows = buffer.sample_rows(64)
    assert rows.shape == (3, 64)
    for k in range(3):
        assert (buffer.subtasks[rows[k]] == k).all()
    batch = buffer.sample_subtasks(32)
    assert batch.observations.shape == (3, 32, 2) and batch.actions.shape == (3, 32, 2)
    assert batch.rewards.shape == (3, 32) and batch.weights.tolist() == [1.0, 1.0, 1.0]
    m = int(batch.completed.sum())
    assert batch.candidate_observations.shape == (m, 3, 2) and batch.completed_index.shape == (m,)


def test_subtasks_without_rows_get_zero_weight():
    successors = np.array([[True, False, False], [True, True, True], [True, True, True]])
    env = NearExitRooms(max_episode_steps=8, initial_subtask=0, successors=successors)
    buffer = MultiTaskReplayBuffer(200, env.observation_space, env.action_space, device="cpu")
    feed(buffer, env, 100)
    assert buffer.rows_available().tolist()[1:] == [0, 0]
    assert buffer.sample_subtasks(8).weights.tolist() == [1.0, 0.0, 0.0]


def test_relabelled_rows_agree_with_the_stored_ones_for_their_own_subtask():
    plain, env = make_buffer(500)
    relabelled = MultiTaskReplayBuffer(
        500, env.observation_space, env.action_space, device="cpu", subtask_functions=env.subtask_functions
    )
    feed(plain, NearExitRooms(max_episode_steps=8), 400, seed=1)
    feed(relabelled, NearExitRooms(max_episode_steps=8), 400, seed=1)
    rows = np.stack([np.flatnonzero(plain.subtasks == k)[:50] for k in range(3)])
    a, b = plain.batch_from_rows(rows), relabelled.batch_from_rows(rows)
    np.testing.assert_allclose(b.rewards.numpy(), a.rewards.numpy(), atol=1e-4)
    np.testing.assert_array_equal(b.completed.numpy(), a.completed.numpy())
    np.testing.assert_allclose(b.candidate_observations.numpy(), a.candidate_observations.numpy(), atol=1e-6)
    np.testing.assert_array_equal(b.candidate_allowed.numpy(), a.candidate_allowed.numpy())
    # With relabelling every row (whose state is not final for k) can train every subtask k.
    assert (relabelled.rows_available() >= 395).all()


def test_bad_buffer_arguments_raise():
    env = RoomsEnv()
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        MultiTaskReplayBuffer(10, env.observation_space, env.action_space, optimize_memory_usage=True)
    with pytest.raises(ValueError, match="Dict"):
        MultiTaskReplayBuffer(10, env.action_space, env.action_space)
    buffer = MultiTaskReplayBuffer(10, env.observation_space, env.action_space, device="cpu")
    with pytest.raises(ValueError, match="empty"):
        buffer.sample_subtasks(4)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(4)


def test_sample_is_the_balanced_batch_of_sample_subtasks():
    buffer, env = make_buffer(500)
    feed(buffer, env, 300)
    np.random.seed(3)  # noqa: NPY002
    a = buffer.sample(16)
    np.random.seed(3)  # noqa: NPY002
    b = buffer.sample_subtasks(16)
    assert a.observations.shape == (3, 16, 2)
    for name in ("observations", "actions", "rewards", "next_observations", "terminals", "candidate_observations"):
        np.testing.assert_array_equal(getattr(a, name).numpy(), getattr(b, name).numpy())


def test_rings_grow_and_stay_oldest_first_through_many_wraps():
    """Rings start at 1,024 rows and double; after wrapping, each holds exactly its live rows in order."""
    env = NearExitRooms(max_episode_steps=8)
    buffer = MultiTaskReplayBuffer(3000, env.observation_space, env.action_space, device="cpu")
    feed(buffer, env, 7500)
    assert buffer.full
    order = np.argsort((np.arange(3000) - buffer.pos) % 3000)  # rows, oldest first
    for k in range(3):
        expected = [int(r) for r in order if buffer.subtasks[r] == k]
        assert buffer._index.rows_of(k).tolist() == expected
        assert len(buffer._index.rings[k]) in (1024, 2048, 3000)
    assert buffer.rows_collected().tolist() == np.bincount(buffer.subtasks, minlength=3).tolist()
    assert buffer.rows_available().tolist() == buffer.rows_collected().tolist()  # no relabelling


def test_relabelled_rings_hold_every_subtask_a_row_can_train():
    env = NearExitRooms(max_episode_steps=8)
    buffer = MultiTaskReplayBuffer(
        300, env.observation_space, env.action_space, device="cpu", subtask_functions=env.subtask_functions
    )
    feed(buffer, env, 900)
    valid = np.stack(
        [~np.asarray(env.subtask_functions.is_complete(buffer.observations, j), dtype=bool) for j in range(3)], 1
    )
    np.testing.assert_array_equal(buffer._index.member, valid)
    for k in range(3):
        assert sorted(buffer._index.rows_of(k).tolist()) == np.flatnonzero(valid[:, k]).tolist()


def test_bytes_per_row_is_close_to_sb3s_dict_buffer():
    from stable_baselines3.common.buffers import DictReplayBuffer

    buffer, env = make_buffer(20_000)
    feed(buffer, env, 2000)
    sb3 = DictReplayBuffer(20_000, env.observation_space, env.action_space, device="cpu")
    sb3_per_row = (
        sum(v.nbytes for v in sb3.observations.values()) * 2
        + sb3.actions.nbytes
        + sb3.rewards.nbytes
        + sb3.dones.nbytes
        + sb3.timeouts.nbytes
    ) / 20_000
    assert sb3_per_row == 52
    # Our rows: 2 x 8 (observations) + 8 (actions) + 4 + 1 + 1 + 1 + 4 + 1 + 1 (subtask timeouts),
    # K = 3 membership bytes, 4 per index entry, and the candidates of the completing share.
    share = buffer.completed[: buffer.size()].mean()
    assert buffer.nbytes_per_row() == pytest.approx(37 + 3 + 4 + share * (3 * 8 + 3))
    assert buffer.nbytes_per_row() < sb3_per_row


def test_candidate_store_starts_small_on_f110():
    from robust_options.envs.f110 import F110Env

    env = F110Env()
    buffer = MultiTaskReplayBuffer(1_000_000, env.observation_space, env.action_space, device="cpu")
    assert buffer.candidate_observations.nbytes < 25e6  # 1,024 slots, not 62,500 (1.29 GiB)


def test_not_enough_memory_warns_as_sb3_does(monkeypatch):
    """Where psutil is installed (as for SB3's buffers), a buffer that cannot fit warns with SB3's message."""
    from types import SimpleNamespace

    import robust_options.algos.rosac.buffers as buffers

    fake = SimpleNamespace(virtual_memory=lambda: SimpleNamespace(available=1000))
    monkeypatch.setattr(buffers, "psutil", fake)
    env = RoomsEnv()
    with pytest.warns(UserWarning, match="not have apparently enough memory"):
        MultiTaskReplayBuffer(10_000, env.observation_space, env.action_space, device="cpu")


@pytest.mark.parametrize("relabel", [False, True])
def test_a_pickled_buffer_holds_only_its_written_rows_and_comes_back_identical(relabel):
    buffer, env = make_buffer(50_000, relabel=relabel)
    feed(buffer, env, 300)
    data = pickle.dumps(buffer)
    assert len(data) < 300 * 200 < buffer.nbytes() / 10  # about 300 rows, not 50,000
    restored = pickle.loads(data)
    assert (restored.pos, restored.full, restored.buffer_size) == (300, False, 50_000)
    for old, new in zip(buffer._row_arrays(), restored._row_arrays()):
        assert new.shape == old.shape and new.dtype == old.dtype
        np.testing.assert_array_equal(new, old)  # slots past pos are -1 on both sides
    assert restored.dones is restored.terminals
    np.testing.assert_array_equal(restored._index.member, buffer._index.member)
    np.random.seed(5)  # noqa: NPY002
    before = buffer.sample_subtasks(16)
    np.random.seed(5)  # noqa: NPY002
    after = restored.sample_subtasks(16)
    for field in ("observations", "rewards", "next_observations", "completed_index", "candidate_observations"):
        np.testing.assert_array_equal(getattr(before, field).numpy(), getattr(after, field).numpy())
    # Both go on the same way: new rows, then wrapping (a full buffer pickles every row).
    for b in (buffer, restored):
        feed(b, env, 200, seed=1)
    np.testing.assert_array_equal(buffer.rewards, restored.rewards)
    small, small_env = make_buffer(40, relabel=relabel)
    feed(small, small_env, 90)
    again = pickle.loads(pickle.dumps(small))
    assert again.full and again.pos == small.pos
    for old, new in zip(small._row_arrays(), again._row_arrays()):
        np.testing.assert_array_equal(new, old)


def feed_sb3(buffer, steps: int, seed: int = 0) -> None:
    """Add ``steps`` random transitions to an SB3 (Dict)ReplayBuffer of one env."""
    rng = np.random.default_rng(seed)

    def observation():
        if isinstance(buffer.observation_space, spaces.Dict):
            return {k: rng.normal(size=(1, *s.shape)).astype(np.float32) for k, s in buffer.observation_space.items()}
        return rng.normal(size=(1, 3)).astype(np.float32)

    for t in range(steps):
        done = np.array([t % 7 == 6])
        infos = [{"TimeLimit.truncated": bool(t % 14 == 13)}]
        buffer.add(observation(), observation(), rng.uniform(-1, 1, (1, 2)), rng.normal(size=1), done, infos)


SB3_SPACES = {
    "dict": spaces.Dict({"observation": spaces.Box(-1, 1, (3,)), "subtask": spaces.Box(0, 1, (4,))}),
    "box": spaces.Box(-1, 1, (3,)),
}


@pytest.mark.parametrize(
    "cls, kind, optimize",
    [(CompactDictReplayBuffer, "dict", False), (CompactReplayBuffer, "box", False), (CompactReplayBuffer, "box", True)],
)
def test_sb3_buffers_pickle_only_their_written_rows_and_come_back_identical(cls, kind, optimize):
    def make(size):
        kwargs = dict(optimize_memory_usage=True, handle_timeout_termination=False) if optimize else {}
        return cls(size, SB3_SPACES[kind], spaces.Box(-1, 1, (2,)), device="cpu", **kwargs)

    def arrays(b):
        def flat(value):
            return list(value.values()) if isinstance(value, dict) else [value]

        names = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
        return [a for name in names if getattr(b, name, None) is not None for a in flat(getattr(b, name))]

    buffer = make(50_000)
    feed_sb3(buffer, 300)
    data = pickle.dumps(buffer)
    assert len(data) < 300 * 200 < sum(a.nbytes for a in arrays(buffer)) / 10  # about 300 rows, not 50,000
    restored = pickle.loads(data)
    assert (restored.pos, restored.full, restored.buffer_size) == (300, False, 50_000)
    for old, new in zip(arrays(buffer), arrays(restored), strict=True):
        assert new.shape == old.shape and new.dtype == old.dtype
        np.testing.assert_array_equal(new, old)
    np.random.seed(5)  # noqa: NPY002
    before = buffer.sample(16)
    np.random.seed(5)  # noqa: NPY002
    after = restored.sample(16)
    np.testing.assert_array_equal(before.rewards.numpy(), after.rewards.numpy())
    np.testing.assert_array_equal(before.dones.numpy(), after.dones.numpy())
    for b in (buffer, restored):
        feed_sb3(b, 200, seed=1)
    for old, new in zip(arrays(buffer), arrays(restored), strict=True):
        np.testing.assert_array_equal(new, old)
    small = make(40)
    feed_sb3(small, 90)
    again = pickle.loads(pickle.dumps(small))
    assert again.full and again.pos == small.pos
    for old, new in zip(arrays(small), arrays(again), strict=True):
        np.testing.assert_array_equal(new, old)


def test_the_registry_s_sac_keeps_a_compact_buffer_unless_given_another():
    import gymnasium as gym
    from stable_baselines3.common.buffers import DictReplayBuffer

    from robust_options.algos.registry import get_algorithm

    make = get_algorithm("sac").make
    model = make(gym.make("RobustRooms-v0"), seed=0, buffer_size=20_000, learning_starts=10)
    assert type(model.replay_buffer) is CompactDictReplayBuffer
    model.learn(40)
    assert len(pickle.dumps(model.replay_buffer)) < 40 * 200
    plain = make(gym.make("RobustRooms-v0"), seed=0, buffer_size=100, replay_buffer_class=DictReplayBuffer)
    assert type(plain.replay_buffer) is DictReplayBuffer
