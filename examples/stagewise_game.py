"""Play the stagewise zero-sum game of RobustRooms-v0 with PettingZoo's AEC loop.

The options move until a subtask is completed; then the adversary picks the next subtask among
the allowed ones (``action_mask``), seeing the post-jump observation of every candidate.

    python examples/stagewise_game.py
"""

from __future__ import annotations

import numpy as np

from robust_options.envs.game import env as stagewise_game


def main() -> None:
    game = stagewise_game("RobustRooms-v0")
    game.reset(seed=0)
    rng = np.random.default_rng(0)
    returns = dict.fromkeys(game.possible_agents, 0.0)
    for agent in game.agent_iter():
        observation, reward, terminated, truncated, info = game.last()
        returns[agent] += reward
        if terminated or truncated:
            action = None
        elif agent == "adversary":
            allowed = np.flatnonzero(observation["action_mask"])
            action = int(rng.choice(allowed))
            print(
                f"adversary: after {game.unwrapped.subtasks[observation['completed_subtask']]!r}, "
                f"next {game.unwrapped.subtasks[action]!r}"
            )
        else:
            action = game.action_space(agent).sample()
        game.step(action)
    print({agent: round(value, 2) for agent, value in returns.items()}, "(zero-sum)")


if __name__ == "__main__":
    main()
