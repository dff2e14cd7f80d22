"""Names under which algorithms are known to the CLI and the benchmarks.

Each :class:`AlgorithmSpec` says how to build a model on an env, how to load a saved one, and the
paper's hyperparameters per env id (read from the env table, :mod:`robust_options.envs.registry`), so
``robust-options train rooms --algo rosac`` and a benchmark script build exactly the same model.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import re
from collections.abc import Callable, Mapping, Sequence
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
            (``learn``, ``save``, ``predict``, ``num_timesteps``); default: ``cls(policy, env, ...)``
            (``cls(env, ...)`` without a ``policy``).
        load: ``load(path, env=None, **kwargs) -> model`` (kwargs as SB3's ``load``: ``force_reset``,
            ``device``); default: ``cls.load``.
        defaults: env id -> default hyperparameters for that env (``"*"``: any other env).
        cls: the algorithm's class, or ``"module:Class"`` to import it on first use (so that listing
            the algorithms imports none of them); it tells which hyperparameters ``make`` accepts.
            Needed unless both ``make`` and ``load`` are given.
        policy: the policy (an SB3 policy name or class) the default ``make`` passes first.
    """

    name: str
    description: str
    make: Callable[..., Any] = None  # type: ignore[assignment]  # filled from cls in __post_init__
    load: Callable[..., Any] = None  # type: ignore[assignment]
    defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    cls: type | str | None = None
    policy: Any = None

    def __post_init__(self) -> None:
        if self.cls is None and (self.make is None or self.load is None):
            raise ValueError(
                f"cls: algorithm {self.name!r} needs a class (or 'module:Class') unless make and load are given"
            )
        if isinstance(self.cls, str) and not re.fullmatch(r"[\w.]+:[\w.]+", self.cls):
            raise ValueError(f"cls: {self.cls!r} is not 'module:Class'")
        # The frozen dataclass's fields are set once here, as its own __init__ does.
        if self.make is None:
            object.__setattr__(self, "make", functools.partial(_make_from_class, self))
        if self.load is None:
            object.__setattr__(self, "load", functools.partial(_load_from_class, self))

    def hyperparameters(self, env_id: str | None, **overrides: Any) -> dict[str, Any]:
        """The defaults for ``env_id`` (or ``"*"``), updated with ``overrides``."""
        base = self.defaults.get(env_id or "", self.defaults.get("*", {}))
        return {**base, **overrides}

    def algorithm_class(self) -> Any:
        """The algorithm's class (a ``type``), imported now if ``cls`` names it; ``None`` if none was given."""
        if isinstance(self.cls, str):
            module, _, attribute = self.cls.partition(":")
            found: Any = importlib.import_module(module)
            for part in attribute.split("."):
                found = getattr(found, part)
            return found
        return self.cls

    def accepted_parameters(self) -> set[str] | None:
        """The hyperparameter names ``make`` accepts, or ``None`` where that cannot be told.

        Read from ``make``'s own signature, or, where it forwards ``**hyperparameters``, from the
        class's constructors up the MRO while they forward ``**kwargs``; ``None`` for a class that
        cannot be imported (the check cannot be done) or constructors that take any keyword.
        """
        names = _keywords(self.make)
        if names is not None:
            return names
        accepted: set[str] = set()
        for init in self._constructors():
            found = _keywords(init, skip=_NOT_HYPERPARAMETERS)
            if found is not None:
                return accepted | found
            accepted |= _keywords(init, skip=_NOT_HYPERPARAMETERS, partial=True) or set()
        return None

    def default_value(self, env_id: str | None, name: str) -> Any:
        """What ``make`` gives ``name`` on ``env_id`` when it is not passed: the env's default, else the
        constructor's; ``None`` where neither says."""
        defaults = self.hyperparameters(env_id)
        if name in defaults:
            return defaults[name]
        for init in self._constructors():
            parameter = inspect.signature(init).parameters.get(name)
            if parameter is not None and parameter.default is not inspect.Parameter.empty:
                return parameter.default
        return None

    def _constructors(self) -> list[Callable[..., Any]]:
        """The ``__init__`` methods of the class's MRO, nearest first; none if it cannot be imported."""
        try:
            cls = self.algorithm_class()
        except ImportError:
            return []
        if not isinstance(cls, type):
            return []
        return [klass.__dict__["__init__"] for klass in cls.__mro__ if "__init__" in klass.__dict__]


# Constructor arguments that are not hyperparameters: the run sets them.
_NOT_HYPERPARAMETERS = ("self", "policy", "env", "seed", "verbose")


def _keywords(function: Any, skip: Sequence[str] = ("seed", "verbose"), partial: bool = False) -> set[str] | None:
    """Named keyword parameters of ``function`` but ``skip`` and private ones; ``None`` if it takes
    ``**kwargs`` (unless ``partial``) or has no signature."""
    try:
        parameters = inspect.signature(function).parameters.values()
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in parameters) and not partial:
        return None
    return {
        p.name
        for p in parameters
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name not in skip and not p.name.startswith("_")
    }


def _make_from_class(spec: AlgorithmSpec, env: Any, *, seed: int | None = None, verbose: int = 0, **kwargs: Any) -> Any:
    cls = spec.algorithm_class()
    assert cls is not None  # __post_init__ refuses a spec with neither
    args = (spec.policy, env) if spec.policy is not None else (env,)
    return cls(*args, seed=seed, verbose=verbose, **kwargs)


def _load_from_class(spec: AlgorithmSpec, path: Any, env: Any = None, **kwargs: Any) -> Any:
    cls = spec.algorithm_class()
    assert cls is not None
    return cls.load(path, env=env, **kwargs)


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

    from robust_options.algos.common.buffers import CompactDictReplayBuffer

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
        cls="stable_baselines3:SAC",
        defaults=EnvTable(lambda info: info.settings("sac"), extra={"*": dict(learning_starts=1_000)}),
    )
)


def _paper_defaults(module: str, table: str) -> dict[str, dict[str, Any]]:
    """A per-env hyperparameter table of ``module`` (the one the algorithm resolves itself), in
    ``make``'s terms: the policy's options (``net_arch``, and ROSAC's ``POLICY_DEFAULTS``) in ``policy_kwargs``."""
    from robust_options.algos.rosac.rosac import POLICY_DEFAULTS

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
        "rosac.rosac",
        "ROSAC",
        "MultiTaskPolicy",
        "DEFAULT_HYPERPARAMETERS",
        "Robust Option SAC (paper Algorithm 2): min over next subtasks in the target, epsilon-greedy adversary (0.15)",
    ),
    (
        "rosac_a",
        "rosac.rosac",
        "ROSAC_a",
        "MultiTaskPolicy",
        "DEFAULT_HYPERPARAMETERS",
        "ROSAC_a ablation: ROSAC with a uniformly random training adversary (epsilon = 1)",
    ),
    (
        "arosac",
        "arosac.arosac",
        "AROSAC",
        "MultiTaskPolicy",
        "AROSAC_HYPERPARAMETERS",
        "Asynchronous ROSAC (paper Algorithm 3): one SAC per subtask on its subtask MDP, robust completion reward "
        "from the previous iteration's values, DAgger start states, subtasks in parallel",
    ),
    (
        "dagger",
        "arosac.arosac",
        "DAGGER",
        "MultiTaskPolicy",
        "AROSAC_HYPERPARAMETERS",
        "DAGGER baseline: AROSAC's per-subtask training with the plain completion reward",
    ),
    (
        "naive",
        "arosac.arosac",
        "NAIVE",
        "MultiTaskPolicy",
        "AROSAC_HYPERPARAMETERS",
        "NAIVE baseline: per-subtask SAC, plain completion reward, hand-chosen start states, no D",
    ),
):
    register_algorithm(
        AlgorithmSpec(
            _name,
            _description,
            defaults=_paper_defaults(_module, _table),
            cls=f"robust_options.algos.{_module}:{_cls}",
            policy=_policy,
        )
    )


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
    _defaults = getattr(importlib.import_module(f"robust_options.algos.{_module}"), _table)
    _table_copy = {env_id: dict(values) for env_id, values in _defaults.items()}
    register_algorithm(
        AlgorithmSpec(_name, _description, defaults=_table_copy, cls=f"robust_options.algos.{_module}:{_cls}")
    )
