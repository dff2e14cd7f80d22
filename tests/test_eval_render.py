"""robust_options.eval.render and ``robust-options render``: rollout videos and stills of the options' paths."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import robust_options  # noqa: F401  (registers the envs)
from robust_options.cli import main
from robust_options.envs.core import RandomAdversary, get_multitask_env
from robust_options.eval.render import plot_option_paths, record_rollout, write_video
from test_eval import ENV_ID, SAFE, TRAP

iio = pytest.importorskip("imageio.v3")


def test_a_rollout_keeps_every_frame_and_each_subtasks_final_frame():
    rollout = record_rollout(TRAP, ENV_ID, ["left", "right", "up"], seed=0)
    # TRAP leaves `right` through the side-lane half, so it crashes in `up` (tests/test_eval.py).
    assert rollout.subtasks == ["left", "right", "up"] == rollout.task
    assert not rollout.success and rollout.subtasks_completed == 2
    assert len(rollout.frames) == 1 + rollout.steps + 2  # the reset, every step, two jumps
    assert len(rollout.subtask_frames) == 3
    assert all(frame.shape == (360, 360, 3) and frame.dtype == np.uint8 for frame in rollout.frames)
    # The frame at a completion is the final state with its whole path, before the jump's frame.
    first_end = next(i for i, f in enumerate(rollout.frames) if f is rollout.subtask_frames[0])
    assert not np.array_equal(rollout.frames[first_end], rollout.frames[first_end + 1])
    assert rollout.fps == 10 and rollout.env_id == ENV_ID


def test_a_random_adversary_rollout_is_seeded_and_the_env_adversary_is_restored():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    installed = RandomAdversary()
    get_multitask_env(env).set_adversary(installed)
    first = record_rollout(SAFE, env, length=4, seed=3)
    assert get_multitask_env(env).adversary is installed
    again = record_rollout(SAFE, env, length=4, seed=3)
    assert first.success and first.subtasks_completed == 4 and len(first.subtasks) == 4
    assert first.task is None  # the adversary picked the subtasks
    assert again.subtasks == first.subtasks and again.steps == first.steps
    assert all(np.array_equal(a, b) for a, b in zip(first.frames, again.frames))


def test_bad_rollout_arguments_are_refused():
    with pytest.raises(ValueError, match="either task, or adversary and length"):
        record_rollout(SAFE, ENV_ID, ["left"], length=2)
    with pytest.raises(ValueError, match="length is required"):
        record_rollout(SAFE, ENV_ID)
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        record_rollout(SAFE, gym.make(ENV_ID), length=1)
    with pytest.raises(ValueError, match="task"):
        record_rollout(SAFE, ENV_ID, ["left", "down"])


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_videos_read_back_with_every_frame(tmp_path, suffix):
    rollout = record_rollout(SAFE, ENV_ID, ["up", "left"], seed=1)
    out = write_video(rollout.frames, tmp_path / f"video{suffix}", fps=rollout.fps)
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == len(rollout.frames) and frames.shape[1:3] == (360, 360)
    # gif keeps the few flat colours of a frame; mp4 is lossy, so compare on average.
    error = np.abs(frames[..., :3].astype(float) - np.stack(rollout.frames).astype(float)).mean()
    assert error < (1.0 if suffix == ".gif" else 8.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # no temporary file left behind


def test_outputs_are_not_overwritten_unless_asked(tmp_path):
    rollout = record_rollout(SAFE, ENV_ID, ["up"], seed=0)
    out = tmp_path / "video.gif"
    out.write_text("mine")
    with pytest.raises(ValueError, match="exists; pass overwrite=True"):
        write_video(rollout.frames, out)
    assert out.read_text() == "mine"
    write_video(rollout.frames, out, overwrite=True)
    assert iio.imread(out, index=None).shape[0] == len(rollout.frames)
    with pytest.raises(ValueError, match="must end in one of"):
        write_video(rollout.frames, tmp_path / "video.avi")
    with pytest.raises(ValueError, match="must end in one of"):
        plot_option_paths(rollout, tmp_path / "paths.jpg")


def test_the_still_has_one_panel_per_subtask(tmp_path):
    rollout = record_rollout(TRAP, ENV_ID, ["left", "right", "up"], seed=0)
    out = plot_option_paths(rollout, tmp_path / "paths.png")
    image = iio.imread(out)
    assert image.shape[1] > 2.5 * image.shape[0]  # three square panels side by side
    single = plot_option_paths(record_rollout(SAFE, ENV_ID, ["up"], seed=0), tmp_path / "one.png")
    assert iio.imread(single).shape[1] < image.shape[1] / 2


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A run directory as 'train' writes it, around a SAC model trained for a few steps."""
    from stable_baselines3 import SAC

    run_dir = tmp_path_factory.mktemp("run")
    model = SAC("MultiInputPolicy", gym.make(ENV_ID), learning_starts=10, policy_kwargs={"net_arch": [8]}, seed=0)
    model.learn(20)
    model.save(run_dir / "model.zip")
    (run_dir / "run.json").write_text(json.dumps({"algo": "sac", "env_id": ENV_ID, "env_kwargs": {}}))
    return run_dir


def test_cli_render_writes_the_video_and_the_still(tiny_run, tmp_path, capsys):
    out = tmp_path / "video.gif"
    assert main(["render", str(tiny_run), "--task", "left,right,up", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "left -> right" in printed and "video written to" in printed
    assert iio.imread(out, index=None).shape[0] >= 2
    assert (tmp_path / "video_paths.png").is_file()
    with pytest.raises(SystemExit) as exit_:
        main(["render", str(tiny_run), "--task", "left", "--out", str(out)])
    assert exit_.value.code == 2 and "exists (pass --overwrite" in capsys.readouterr().err
    still = tmp_path / "worst.png"
    argv = ["render", str(tiny_run), "--adversary", "exhaustive", "--length", "2", "--episodes", "1"]
    assert main([*argv, "--out", str(tmp_path / "worst.mp4"), "--still", str(still)]) == 0
    assert "exhaustive adversary's task" in capsys.readouterr().out and still.is_file()


def test_gymnasiums_human_rendering_shows_the_rgb_array_frames(monkeypatch):
    """Gymnasium's HumanRendering (pygame) works on the envs; the env's own human mode stays matplotlib."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # no display in the test run
    pytest.importorskip("pygame")
    from gymnasium.wrappers import HumanRendering

    env = HumanRendering(gym.make(ENV_ID, render_mode="rgb_array"))
    env.metadata = {**env.metadata, "render_fps": 1000}  # do not wait 0.1 s per frame here
    observation, _ = env.reset(seed=0)
    for _ in range(3):
        action = SAFE.predict({k: np.asarray(v)[None] for k, v in observation.items()})[0][0]
        observation, *_ = env.step(action)
    assert env.render_mode == "human" and env.window is not None
    env.close()
    assert "human" in gym.make(ENV_ID).metadata["render_modes"]  # make(..., render_mode="human") keeps the env's window


@pytest.mark.parametrize("env_id", ["RobustRooms-v0", "RobustGridRooms-v0"])
def test_gymnasium_s_record_video_records_the_envs(env_id, tmp_path):
    pytest.importorskip("moviepy", reason="RecordVideo needs moviepy: pip install robust-options[video]")
    env = gym.wrappers.RecordVideo(
        gym.make(env_id, render_mode="rgb_array"), str(tmp_path), episode_trigger=lambda _: True, disable_logger=True
    )
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(20):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            break
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
