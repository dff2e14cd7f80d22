"""Experiment specs: the paper's figures (and a user's own experiments) as TOML files.

A spec names one env, the methods compared on it, their step budgets and hyperparameters, the seeds,
and how the runs are evaluated and summarised. The shipped specs (``rooms``, ``f110``,
``rooms-ablation``, in ``specs/`` beside this module) reproduce the paper's Figures 3, 4 and 5;
``docs/reproduce.md`` describes every table and key. In short::

    [experiment]
    name = "rooms"
    env = "rooms"                  # a short name (rooms, grid, f110) or a registered Gymnasium id
    seeds = 10                     # seeds 0 .. seeds-1
    steps = 500_000                # env steps per run (a method may set its own)

    [evaluation]                   # RobustEvalCallback's settings, the same for every method
    freq = 20_000
    adversaries = ["random", "mcts"]
    # episodes, mcts_simulations, length: left out, the env's (its registry entry: 100, 1000 and
    # 5 on Rooms)

    [summary]
    budgets = [100_000, 500_000]   # summary.md reports every metric at these steps and at the end

    [methods.rosac]                # a method: a registered algorithm ('algo', default the name)
    label = "ROSAC"
    hyperparameters = { }          # on top of the registry's defaults for the env ('library' settings)
    [methods.rosac.paper]          # on top of those under --settings paper: the authors' conditions
    relabel = false

Loading checks every key, type and name, and refuses a mistake with the spec file's line:
unknown keys, an env that is not registered, a method whose algorithm is not in the registry
(read when the spec is checked, so algorithms registered later are found) and hyperparameter
names that the algorithm's constructor does not take. The paper tables are checked against the
constructor only when they are used (``settings="paper"``), since they may name options that an
installed version does not have yet.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

from robust_options._validation import MAX_SEEDS, MAX_STEPS
from robust_options.envs.registry import resolve_env_id
from robust_options.eval.evaluate import default_evaluation_episodes, default_mcts_simulations

__all__ = [
    "ADVERSARIES",
    "EXPERIMENTS",
    "SETTINGS",
    "EvaluationSpec",
    "ExperimentSpec",
    "MethodSpec",
    "SpecError",
    "load_spec",
    "spec_path",
]

#: the shipped experiments: name -> the paper's figure.
EXPERIMENTS: dict[str, str] = {"rooms": "Figure 3", "f110": "Figure 4", "rooms-ablation": "Figure 5"}
#: the settings a sweep can run under ("both": every method with a paper table in both).
SETTINGS = ("library", "paper", "both")
ADVERSARIES = ("random", "mcts", "exhaustive")
_METHOD_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
# An experiment's name becomes a folder name (runs/reproduce-<name>): no separators, no dots.
_EXPERIMENT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


class SpecError(ValueError):
    """A spec file is malformed; the message starts with ``file:line:`` where the line is known."""


@dataclass(frozen=True)
class EvaluationSpec:
    """How every run of an experiment is evaluated during training (see ``RobustEvalCallback``).

    Attributes:
        freq: evaluate every this many env steps (scaled by ``--scale``).
        episodes: episodes per evaluation and adversary (``None``: the env's, the paper's 100 on
            Rooms and F1/10th; :func:`~robust_options.eval.default_evaluation_episodes`).
        length: subtasks per evaluation task (``None``: the paper's for the env).
        adversaries: ``random``, ``mcts`` and/or ``exhaustive`` (paper: random and MCTS).
        seed: the evaluation seed, the same at every evaluation of every run.
        mcts_simulations, mcts_parallel: the MCTS adversary's budget (``None``: the env's, the
            paper's 1000 on Rooms and F1/10th; :func:`~robust_options.eval.default_mcts_simulations`)
            and batch.
        checkpoint_freq: save a checkpoint every this many env steps (``None``: the run layer's
            default; scaled by ``--scale``).

    :func:`load_spec` fills in the env's budget where the spec file leaves it out, so a loaded
    spec's ``episodes`` and ``mcts_simulations`` are the numbers its runs evaluate with.
    """

    freq: int = 10_000
    episodes: int | None = None
    length: int | None = None
    adversaries: tuple[str, ...] = ("random", "mcts")
    seed: int = 0
    mcts_simulations: int | None = None
    mcts_parallel: int = 1
    checkpoint_freq: int | None = None


@dataclass(frozen=True)
class MethodSpec:
    """One method of an experiment.

    Attributes:
        name: the spec's key (``[methods.<name>]``), which names the method's run folders.
        algo: the registered algorithm (:mod:`robust_options.algos.registry`).
        label: the legend's and summary's name.
        steps: env steps per run (``None``: the experiment's).
        cpus: CPUs a run of this method uses (its torch threads, and its Ray task's ``num_cpus``).
        hyperparameters: overrides of the registry's defaults under the library's settings.
        paper: further overrides under the authors' settings (empty: the method runs the same in both).
        notes: free text for the docs and the summary.
        line: the spec line of ``[methods.<name>]``.
        hyperparameter_lines, paper_lines: hyperparameter name -> its spec line, for errors.
    """

    name: str
    algo: str
    label: str
    steps: int | None = None
    cpus: int = 1
    hyperparameters: Mapping[str, Any] = field(default_factory=dict)
    paper: Mapping[str, Any] = field(default_factory=dict)
    notes: str = ""
    line: int | None = None
    hyperparameter_lines: Mapping[str, int | None] = field(default_factory=dict)
    paper_lines: Mapping[str, int | None] = field(default_factory=dict)


@dataclass(frozen=True)
class ExperimentSpec:
    """A parsed, checked experiment spec (:func:`load_spec`).

    Attributes:
        name, title, description: the experiment's name and what it reproduces.
        env: the env as written in the spec; ``env_id``: its registered Gymnasium id.
        env_kwargs: constructor kwargs of the env.
        seeds: how many seeds (0 .. seeds-1) each method runs.
        steps: env steps per run, unless a method sets its own.
        step_hyperparameters: hyperparameters counted in env steps, which ``--scale`` multiplies
            with the budgets when ``--scale-step-hyperparameters`` is given (never otherwise).
        evaluation: the periodic evaluation.
        budgets: env steps at which the summary reports every metric (besides the end).
        methods: name -> method, in the spec's order.
        path: the spec file.
    """

    name: str
    env: str
    env_id: str
    seeds: int
    steps: int
    methods: Mapping[str, MethodSpec]
    evaluation: EvaluationSpec = EvaluationSpec()
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    title: str = ""
    description: str = ""
    step_hyperparameters: tuple[str, ...] = ()
    budgets: tuple[int, ...] = ()
    path: Path | None = None

    def check_methods(self, names: Sequence[str] | None = None, settings: str = "library") -> list[MethodSpec]:
        """The methods ``names`` (default: all), checked against the algorithm registry now.

        Raises :class:`SpecError` (with the spec line) for a method whose algorithm is not
        registered, or whose hyperparameters (and, for ``settings`` ``"paper"``/``"both"``, paper
        table) its constructor does not take; ``ValueError`` for a name the spec does not have.
        """
        if settings not in SETTINGS:
            raise ValueError(f"settings must be one of {SETTINGS}, got {settings!r}")
        if names is None:
            names = list(self.methods)
        unknown = [name for name in names if name not in self.methods]
        if unknown:
            raise ValueError(f"methods: {unknown} are not methods of the {self.name!r} spec ({sorted(self.methods)})")
        if len(set(names)) != len(names):
            raise ValueError(f"methods: a method is named twice in {list(names)}")
        algorithms = _registered_algorithms()
        chosen = []
        for name in names:
            method = self.methods[name]
            where = _where(self.path, method.line)
            if method.algo not in algorithms:
                raise SpecError(
                    f"{where}method {name!r}: unknown algorithm {method.algo!r}; registered are {sorted(algorithms)} "
                    f"(leave it out with --methods to run the others)"
                )
            accepted = algorithms[method.algo].accepted_parameters()
            tables: list[tuple[str, Mapping[str, Any], Mapping[str, int | None]]] = [
                ("hyperparameters", method.hyperparameters, method.hyperparameter_lines)
            ]
            if settings != "library":
                tables.append(("paper", method.paper, method.paper_lines))
            for table, values, lines in tables:
                for key in values:
                    if accepted is not None and key not in accepted:
                        line = lines.get(key, method.line)
                        raise SpecError(
                            f"{_where(self.path, line)}[methods.{name}.{table}]: {method.algo} takes no "
                            f"hyperparameter {key!r}; it takes {sorted(accepted)}"
                        )
            chosen.append(method)
        return chosen


def spec_path(experiment: str | Path) -> Path:
    """The spec file of a shipped experiment (``rooms``, ``f110``, ``rooms-ablation``) or a path as given."""
    name = str(experiment)
    if name in EXPERIMENTS:
        return Path(str(resources.files("robust_options.experiments") / "specs" / f"{name}.toml"))
    path = Path(experiment)
    if path.suffix != ".toml" or not path.is_file():
        raise ValueError(
            f"experiment: {name!r} is neither a shipped experiment ({', '.join(EXPERIMENTS)}) nor a .toml spec file"
        )
    return path


def load_spec(experiment: str | Path) -> ExperimentSpec:
    """Read and check a spec: a shipped experiment's name or the path of a TOML file.

    Every key, type and the env are checked here; the methods' algorithms and hyperparameter
    names by :meth:`ExperimentSpec.check_methods`, when the methods to run are known.
    """
    path = spec_path(experiment)
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise SpecError(f"{path}: not valid TOML: {error}") from error
    lines = _key_lines(text)
    return _parse(data, lines, path)


# ---------------------------------------------------------------------------------- parsing
_EXPERIMENT_KEYS = ("name", "title", "description", "env", "env_kwargs", "seeds", "steps", "step_hyperparameters")
_EVALUATION_KEYS = (
    "freq",
    "episodes",
    "length",
    "adversaries",
    "seed",
    "mcts_simulations",
    "mcts_parallel",
    "checkpoint_freq",
)
_METHOD_KEYS = ("algo", "label", "steps", "cpus", "hyperparameters", "paper", "notes")
_TOP_KEYS = ("experiment", "evaluation", "summary", "methods")


class _Reader:
    """Typed access to one table of the spec, errors carrying the line of the offending key."""

    def __init__(self, table: Any, where: tuple[str, ...], lines: dict[tuple[str, ...], int], path: Path) -> None:
        self.where, self.lines, self.path = where, lines, path
        if not isinstance(table, dict):
            self.fail((), f"[{'.'.join(where)}] must be a table, got {type(table).__name__}")
        self.table = table

    def line(self, key: tuple[str, ...] = ()) -> int | None:
        return _line_of(self.lines, self.where + key)

    def fail(self, key: tuple[str, ...], message: str) -> NoReturn:
        raise SpecError(f"{_where(self.path, self.line(key))}{message}")

    def known(self, keys: Sequence[str]) -> None:
        for key in self.table:
            if key not in keys:
                self.fail((key,), f"unknown key {key!r} in [{'.'.join(self.where)}]; the keys are {', '.join(keys)}")

    def _name(self, key: str) -> str:
        return f"{'.'.join(self.where)}.{key}"

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = None, *, required: bool = False) -> Any:
        if key not in self.table:
            if required:
                self.fail((), f"[{'.'.join(self.where)}] needs the key {key!r}")
            return default
        value = self.table[key]
        if (isinstance(value, bool) and kind is not bool) or not isinstance(value, kind):
            expected = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            self.fail((key,), f"{self._name(key)} must be {expected}, got {value!r}")
        return value

    def integer(
        self, key: str, default: Any = None, *, minimum: int = 1, maximum: int | None = None, required: bool = False
    ) -> Any:
        value = self.get(key, int, default, required=required)
        if key in self.table and value < minimum:
            self.fail((key,), f"{self._name(key)} must be at least {minimum}, got {value}")
        if key in self.table and maximum is not None and value > maximum:
            self.fail((key,), f"{self._name(key)} must be at most {maximum:,}, got {value:,}")
        return value

    def strings(self, key: str, default: tuple[str, ...]) -> tuple[str, ...]:
        value = self.get(key, list, None)
        if value is None:
            return default
        if not all(isinstance(item, str) for item in value):
            self.fail((key,), f"{self._name(key)} must be a list of strings, got {value!r}")
        return tuple(value)


def _parse(data: dict[str, Any], lines: dict[tuple[str, ...], int], path: Path) -> ExperimentSpec:
    top = _Reader(data, (), lines, path)
    for key in data:
        if key not in _TOP_KEYS:
            top.fail((key,), f"unknown table [{key}]; the tables are {', '.join(f'[{k}]' for k in _TOP_KEYS)}")
    if "experiment" not in data:
        raise SpecError(f"{path}: a spec needs an [experiment] table")
    experiment = _Reader(data["experiment"], ("experiment",), lines, path)
    experiment.known(_EXPERIMENT_KEYS)
    name = experiment.get("name", str, required=True)
    if not _EXPERIMENT_NAME.match(name):
        experiment.fail(
            ("name",),
            f"experiment.name {name!r}: a name is letters, digits, '_' and '-', starting with a letter or digit "
            "(it names the sweep's folder, runs/reproduce-<name>)",
        )
    env = experiment.get("env", str, required=True)
    try:
        env_id = resolve_env_id(env)
    except ValueError as error:
        experiment.fail(("env",), f"experiment.env: {error}")
    env_kwargs = experiment.get("env_kwargs", dict, {})
    seeds = experiment.integer("seeds", maximum=MAX_SEEDS, required=True)
    steps = experiment.integer("steps", maximum=MAX_STEPS, required=True)
    step_hyperparameters = experiment.strings("step_hyperparameters", ())

    evaluation_table = _Reader(data.get("evaluation", {}), ("evaluation",), lines, path)
    evaluation_table.known(_EVALUATION_KEYS)
    defaults = EvaluationSpec()
    adversaries = evaluation_table.strings("adversaries", defaults.adversaries)
    for adversary in adversaries:
        if adversary not in ADVERSARIES:
            evaluation_table.fail(
                ("adversaries",), f"evaluation.adversaries: unknown adversary {adversary!r}; use {ADVERSARIES}"
            )
    if not adversaries or len(set(adversaries)) != len(adversaries):
        evaluation_table.fail(("adversaries",), "evaluation.adversaries must name distinct adversaries")
    evaluation = EvaluationSpec(
        freq=evaluation_table.integer("freq", defaults.freq),
        episodes=evaluation_table.integer("episodes", default_evaluation_episodes(env_id)),
        length=evaluation_table.integer("length", defaults.length),
        adversaries=adversaries,
        seed=evaluation_table.integer("seed", defaults.seed, minimum=0),
        mcts_simulations=evaluation_table.integer("mcts_simulations", default_mcts_simulations(env_id)),
        mcts_parallel=evaluation_table.integer("mcts_parallel", defaults.mcts_parallel),
        checkpoint_freq=evaluation_table.integer("checkpoint_freq", defaults.checkpoint_freq, minimum=0),
    )

    summary = _Reader(data.get("summary", {}), ("summary",), lines, path)
    summary.known(("budgets",))
    budgets = summary.get("budgets", list, [])
    if not all(isinstance(b, int) and not isinstance(b, bool) and b >= 1 for b in budgets):
        summary.fail(("budgets",), f"summary.budgets must be a list of positive integers, got {budgets!r}")
    if list(budgets) != sorted(set(budgets)):
        summary.fail(("budgets",), f"summary.budgets must be increasing and distinct, got {budgets!r}")

    methods_table = _Reader(data.get("methods", {}), ("methods",), lines, path)
    if not methods_table.table:
        raise SpecError(f"{path}: a spec needs at least one [methods.<name>] table")
    methods = {}
    for method_name in methods_table.table:
        if not _METHOD_NAME.match(method_name):
            methods_table.fail(
                (method_name,),
                f"[methods.{method_name}]: a method name is lower case letters, digits and '_', starting with a letter",
            )
        method = _Reader(methods_table.table[method_name], ("methods", method_name), lines, path)
        method.known(_METHOD_KEYS)
        hyperparameters = method.get("hyperparameters", dict, {})
        paper = method.get("paper", dict, {})
        methods[method_name] = MethodSpec(
            name=method_name,
            algo=method.get("algo", str, method_name).lower(),
            label=method.get("label", str, method_name.upper()),
            steps=method.integer("steps", None, maximum=MAX_STEPS),
            cpus=method.integer("cpus", 1),
            hyperparameters=dict(hyperparameters),
            paper=dict(paper),
            notes=method.get("notes", str, ""),
            line=method.line(),
            hyperparameter_lines={
                key: _line_of(lines, ("methods", method_name, "hyperparameters", key)) for key in hyperparameters
            },
            paper_lines={key: _line_of(lines, ("methods", method_name, "paper", key)) for key in paper},
        )
    return ExperimentSpec(
        name=name,
        title=experiment.get("title", str, ""),
        description=experiment.get("description", str, ""),
        env=env,
        env_id=env_id,
        env_kwargs=dict(env_kwargs),
        seeds=seeds,
        steps=steps,
        step_hyperparameters=step_hyperparameters,
        evaluation=evaluation,
        budgets=tuple(budgets),
        methods=methods,
        path=path,
    )


def _registered_algorithms() -> dict[str, Any]:
    import robust_options.algos  # noqa: F401  (importing the package registers its algorithms)
    from robust_options.algos.registry import ALGORITHMS

    return dict(ALGORITHMS)


# ---------------------------------------------------------------------------------- line numbers
_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_ASSIGNMENT = re.compile(r"^\s*([A-Za-z0-9_\-\.\"' ]+?)\s*=")
_INLINE_KEY = re.compile(r"([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=")


def _split_key(key: str) -> tuple[str, ...]:
    parts = re.findall(r'"[^"]*"|\'[^\']*\'|[^.]+', key)
    return tuple(part.strip().strip("\"'") for part in parts if part.strip())


def _key_lines(text: str) -> dict[tuple[str, ...], int]:
    """Key path -> the 1-based line that defines it (tables, assignments and inline-table keys).

    A line scanner, not a TOML parser: it is used only to name the line of a key that
    ``tomllib`` has already read, so it may stop at constructs it does not follow (multi-line
    strings, nested inline tables) without harm: a lookup then falls back to the enclosing key.
    """
    lines: dict[tuple[str, ...], int] = {}
    table: tuple[str, ...] = ()
    in_multiline = False
    for number, raw in enumerate(text.splitlines(), start=1):
        if in_multiline:
            in_multiline = raw.count('"""') % 2 == 0 and raw.count("'''") % 2 == 0
            continue
        header = _HEADER.match(raw)
        if header and "=" not in raw.split("#")[0]:
            table = _split_key(header.group(1))
            lines.setdefault(table, number)
            continue
        assignment = _ASSIGNMENT.match(raw)
        if not assignment:
            continue
        key = table + _split_key(assignment.group(1))
        lines.setdefault(key, number)
        for prefix_length in range(len(table) + 1, len(key)):
            lines.setdefault(key[:prefix_length], number)
        rest = raw[assignment.end() :]
        if rest.strip().startswith("{"):
            for inner in _INLINE_KEY.findall(rest):
                lines.setdefault((*key, inner.strip('"')), number)
        if rest.count('"""') % 2 == 1 or rest.count("'''") % 2 == 1:
            in_multiline = True
    return lines


def _line_of(lines: dict[tuple[str, ...], int], key: tuple[str, ...]) -> int | None:
    for length in range(len(key), 0, -1):
        if key[:length] in lines:
            return lines[key[:length]]
    return None


def _where(path: Path | None, line: int | None) -> str:
    if path is None:
        return ""
    return f"{path}:{line}: " if line is not None else f"{path}: "
