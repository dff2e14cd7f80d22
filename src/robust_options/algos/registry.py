"""Names under which algorithms are known to the CLI and the benchmarks.

Each :class:`AlgorithmSpec` says how to build a model on an env, how to load a saved one, and the
paper's hyperparameters per env id (read from the env table, :mod:`robust_options.envs.registry`), so
``robust-options train rooms --algo rosac`` and a benchmark script build exactly the same model.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from robust_options.envs.registry import EnvTable

__all__ = ["ALGORITHMS", "AlgorithmSpec", "get_algorithm", "register_algorithm"]


@dataclass(frozen=True)
class AlgorithmSpec:
    """How to build, load and configure one algorithm.

    Attributes:
        name: the CLI name (lower case).
        description: one line for ``--help``.
        make: ``make(env, *, seed, verbose, **hyperparameters) -> model`` with SB3's API
            (``learn``, ``save``, ``predict``, ``num_timesteps``).
        load: ``load(path, env=None, **kwargs) -> model`` (kwargs as SB3's ``load``: ``force_reset``, ``device``).
        defaults: env id -> default hyperparameters for that env (``"*"``: any other env).
    """

    name: str
    description: str
    make: Callable[..., Any]
    load: Callable[..., Any]
    defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def hyperparameters(self, env_id: str | None, **overrides: Any) -> dict[str, Any]:
        """The defaults for ``env_id`` (or ``"*"``), updated with ``overrides``."""
        base = self.defaults.get(env_id or "", self.defaults.get("*", {}))
        return {**base, **overrides}


ALGORITHMS: dict[str, AlgorithmSpec] = {}


def register_algorithm(spec: AlgorithmSpec) -> AlgorithmSpec:
    """Add ``spec`` to :data:`ALGORITHMS` (replacing one of the same name) and return it."""
    ALGORITHMS[spec.name.lower()] = spec
    return spec


def get_algorithm(name: str) -> AlgorithmSpec:
    """Look an algorithm up by name; ``ValueError`` naming the known ones if it is unknown."""
    key = str(name).lower()
    if key not in ALGORITHMS:
        raise ValueError(f"algo: unknown algorithm {name!r}; known are {sorted(ALGORITHMS)}")
    return ALGORITHMS[key]


def _make_sac(env: Any, *, seed: int | None = None, verbose: int = 0, **kwargs: Any) -> Any:
    from stable_baselines3 import SAC

    from robust_options.algos.buffers import CompactDictReplayBuffer

    # SB3's own DictReplayBuffer pickles all buffer_size rows into every checkpoint (8.7 GB on
    # F1/10th, however few were written); this one only the rows written.
    kwargs.setdefault("replay_buffer_class", CompactDictReplayBuffer)
    return SAC("MultiInputPolicy", env, seed=seed, verbose=verbose, **kwargs)


def _load_sac(path: str, env: Any = None, **kwargs: Any) -> Any:
    from stable_baselines3 import SAC

    from robust_options._validation import check_saved_model

    check_saved_model(path, "SAC")
    return SAC.load(path, env=env, **kwargs)


# Plain SAC on the multi-task env (the subtask one-hot encoded by MultiInputPolicy): the paper's
# settings for Rooms / F1/10th, with ROSAC's total batch (K subtasks x per-subtask batch).
register_algorithm(
    AlgorithmSpec(
        name="sac",
        description="Stable-Baselines3 SAC with MultiInputPolicy (one network, subtask one-hot): baseline",
        make=_make_sac,
        load=_load_sac,
        defaults=EnvTable(lambda info: info.settings("sac"), extra={"*": dict(learning_starts=1_000)}),
    )
)


def _algorithm(module: str, cls_name: str, policy: str | None = None):
    """``make`` and ``load`` of ``robust_options.algos.<module>.<cls_name>``, imported on first use."""

    def cls() -> Any:
        return getattr(importlib.import_module(f"robust_options.algos.{module}"), cls_name)

    def make(env: Any, *, seed: int | None = None, verbose: int = 0, **kwargs: Any) -> Any:
        args = (policy, env) if policy is not None else (env,)
        return cls()(*args, seed=seed, verbose=verbose, **kwargs)

    def load(path: str, env: Any = None, **kwargs: Any) -> Any:
        return cls().load(path, env=env, **kwargs)

    return make, load


def _paper_defaults(module: str, table: str) -> dict[str, dict[str, Any]]:
    """A per-env hyperparameter table of ``module`` (the one the algorithm resolves itself), in
    ``make``'s terms: the policy's options (``net_arch``, and ROSAC's ``POLICY_DEFAULTS``) in ``policy_kwargs``."""
    from robust_options.algos.rosac import POLICY_DEFAULTS

    values_by_env = getattr(importlib.import_module(f"robust_options.algos.{module}"), table)
    return {
        env_id: {
            **{k: v for k, v in values.items() if k not in POLICY_DEFAULTS},
            "policy_kwargs": {k: v for k, v in values.items() if k in POLICY_DEFAULTS},
        }
        for env_id, values in values_by_env.items()
    }


for _name, _module, _cls, _policy, _table, _description in (
    (
        "rosac",
        "rosac",
        "ROSAC",
        "MultiTaskPolicy",
        "DEFAULT_HYPERPARAMETERS",
        "Robust Option SAC (paper Algorithm 2): min over next subtasks in the target, epsilon-greedy adversary (0.15)",
    ),
    (
        "rosac_a",
        "rosac",
        "ROSAC_a",
        "MultiTaskPolicy",
        "DEFAULT_HYPERPARAMETERS",
        "ROSAC_a ablation: ROSAC with a uniformly random training adversary (epsilon = 1)",
    ),
    (
        "arosac",
        "arosac",
        "AROSAC",
        None,
        "AROSAC_HYPERPARAMETERS",
        "Asynchronous ROSAC (paper Algorithm 3): one SAC per subtask on its subtask MDP, robust completion reward "
        "from the previous iteration's values, DAgger start states, subtasks in parallel",
    ),
    (
        "dagger",
        "arosac",
        "DAGGER",
        None,
        "AROSAC_HYPERPARAMETERS",
        "DAGGER baseline: AROSAC's per-subtask training with the plain completion reward",
    ),
    (
        "naive",
        "arosac",
        "NAIVE",
        None,
        "AROSAC_HYPERPARAMETERS",
        "NAIVE baseline: per-subtask SAC, plain completion reward, hand-chosen start states, no D",
    ),
):
    _make, _load = _algorithm(_module, _cls, _policy)
    register_algorithm(AlgorithmSpec(_name, _description, _make, _load, defaults=_paper_defaults(_module, _table)))


# The game-solving baselines (algos/baselines): their per-env tables are already in their own terms.
for _name, _module, _cls, _table, _description in (
    (
        "maddpg",
        "baselines.maddpg",
        "MADDPG",
        "MADDPG_HYPERPARAMETERS",
        "MADDPG (Lowe et al. 2017) on the stagewise game played concurrently: options agent and subtask adversary, "
        "zero-sum, centralised critics",
    ),
    (
        "paired",
        "baselines.paired",
        "PAIRED",
        "PAIRED_HYPERPARAMETERS",
        "PAIRED (Dennis et al. 2020): per-subtask PPO protagonist and antagonist, logit-table task adversary "
        "trained by REINFORCE on regret",
    ),
):
    _make, _load = _algorithm(_module, _cls)
    _defaults = getattr(importlib.import_module(f"robust_options.algos.{_module}"), _table)
    _table_copy = {env_id: dict(values) for env_id, values in _defaults.items()}
    register_algorithm(AlgorithmSpec(_name, _description, _make, _load, defaults=_table_copy))
