"""Helpers the run-folder tests share (imported by test modules, as ``cli_runner``)."""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback


class InterruptAt(BaseCallback):
    """Raise KeyboardInterrupt at an env step, as a Ctrl-C landing mid-step would (a hard stop)."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        if self.num_timesteps == self.steps:
            raise KeyboardInterrupt
        return True
