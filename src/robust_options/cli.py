"""The ``robust-options`` command line: train, evaluate and plot robust options.

Examples::

    robust-options list
    robust-options train rooms --algo sac --steps 300000 --seed 0 --out runs/rooms_sac_s0
    robust-options evaluate runs/rooms_sac_s0 --adversary mcts --length 5 --episodes 100
    robust-options plot runs/rooms_*_s* --out figures/rooms.pdf
    robust-options render runs/rooms_sac_s0 --task left,right,up --out rooms.gif
    robust-options reproduce rooms --seeds 3 --out runs/reproduce-rooms

``train`` runs :func:`robust_options.runs.train_run` in its ``--out`` directory (``run.json``,
``eval.csv``, ``logs/``, resumable ``checkpoints/``, ``model.zip``; ``--resume`` continues an
interrupted run, Ctrl-C saves and exits with 130). ``evaluate`` prints a table and writes the
result as JSON. ``plot`` draws the paper's three panels, one curve per algorithm (mean +- std over
the runs given). ``render`` writes a rollout video and a still of the options' paths. ``reproduce`` runs a
paper experiment's sweep (:mod:`robust_options.experiments`) and aggregates it. Algorithms are
whatever the registry (:mod:`robust_options.algos.registry`) holds.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from robust_options.envs import registry as env_registry
from robust_options.envs.registry import SHORT_ENV_NAMES
from robust_options.runs import ADVERSARIES, RunConfig, RunConfigError, RunFolderError

__all__ = ["SHORT_ENV_NAMES", "build_parser", "main", "parse_assignment", "resolve_env_id"]


class UsageError(Exception):
    """A bad argument found after parsing; reported like an argparse error (exit code 2)."""


# ---------------------------------------------------------------------------------- argument types
def _number(convert: type, minimum: float, expected: str):
    """An argparse type: ``convert(text)``, finite and at least ``minimum``."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if not value >= minimum or value == float("inf"):
            raise argparse.ArgumentTypeError(f"must be at least {minimum} (and finite), got {text}")
        return value

    return parse


_positive_int = _number(int, 1, "a positive integer")
_non_negative_int = _number(int, 0, "a non-negative integer")
_non_negative_float = _number(float, 0.0, "a number")


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse ``key=value``; the value as a Python literal (``1e-3``, ``[64, 64]``, ``True``), else a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected key=value with a Python identifier as key, got {text!r}")
    try:
        value = ast.literal_eval(raw.strip())
    except (ValueError, SyntaxError):
        value = raw.strip()
    return key, value


def _adversary_list(text: str) -> list[str]:
    names = [name.strip().lower() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in ADVERSARIES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of {', '.join(ADVERSARIES)}, got {text!r}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"adversaries are listed twice in {text!r}")
    return names


def resolve_env_id(name: str) -> str:
    """``rooms``/``grid``/``f110`` or a registered Gymnasium id -> the id; ``UsageError`` otherwise."""
    try:
        return env_registry.resolve_env_id(name)
    except ValueError as error:
        raise UsageError(f"ENV: {error}") from None


def _algorithms() -> dict[str, Any]:
    import robust_options.algos  # noqa: F401  (importing the package registers its algorithms)
    from robust_options.algos.registry import ALGORITHMS

    return dict(ALGORITHMS)


# ---------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The ``robust-options`` parser; the algorithm choices are read from the registry now."""
    from robust_options import __version__

    algorithms = _algorithms()
    parser = argparse.ArgumentParser(
        prog="robust-options",
        description="Train, evaluate and plot robust options (Robust Subtask Learning, ICML 2023).",
    )
    parser.add_argument("--version", action="version", version=f"robust-options {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    listing = commands.add_parser(
        "list",
        help="list the registered algorithms and environments",
        description="List the registered algorithms and environments.",
    )
    listing.set_defaults(handler=_list, command_parser=listing)

    train = commands.add_parser(
        "train",
        help="train an algorithm on an environment",
        description="Train an algorithm, evaluating it periodically against adversaries (written to DIR/eval.csv).",
    )
    train.add_argument(
        "env",
        metavar="ENV",
        nargs="?",
        help=f"environment: {', '.join(SHORT_ENV_NAMES)} or a full Gymnasium id (with --resume: the run's)",
    )
    train.add_argument(
        "--algo",
        type=str.lower,
        choices=sorted(algorithms),
        metavar="ALGO",
        help=f"algorithm, one of: {', '.join(sorted(algorithms))}",
    )
    train.add_argument(
        "--steps", type=_positive_int, default=None, help="environment steps to train for (with --resume: the run's)"
    )
    train.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    train.add_argument("--out", type=Path, default=None, help="run directory (default runs/<env>_<algo>_s<seed>)")
    train.add_argument(
        "--set",
        dest="overrides",
        type=parse_assignment,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a hyperparameter (Python literal), repeatable",
    )
    train.add_argument(
        "--env-set",
        dest="env_kwargs",
        type=parse_assignment,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="environment constructor kwarg (Python literal), repeatable",
    )
    train.add_argument(
        "--eval-freq",
        type=_non_negative_int,
        default=None,
        help="evaluate every N env steps (default steps/20; 0: never)",
    )
    train.add_argument(
        "--eval-episodes",
        type=_positive_int,
        default=None,
        help="episodes per evaluation (default: the env's, 100 on Rooms; fewer on the MuJoCo envs)",
    )
    train.add_argument(
        "--eval-length",
        type=_positive_int,
        default=None,
        help="subtasks per evaluation task (default: the paper's, 5 on Rooms, 25 on F1/10th)",
    )
    train.add_argument(
        "--eval-adversaries",
        type=_adversary_list,
        default=["random", "mcts"],
        metavar="LIST",
        help="comma-separated adversaries to evaluate against (random,mcts)",
    )
    train.add_argument("--eval-seed", type=int, default=0, help="evaluation seed (default 0)")
    train.add_argument(
        "--mcts-simulations",
        type=_positive_int,
        default=None,
        help="MCTS budget per evaluation (default: the env's, 1000 on Rooms; fewer on the MuJoCo envs)",
    )
    train.add_argument(
        "--mcts-parallel",
        type=_positive_int,
        default=16,
        help="MCTS simulations run at once (default 16; 1: sequential UCT)",
    )
    train.add_argument(
        "--checkpoint-freq",
        type=_non_negative_int,
        default=None,
        help="save a checkpoint every N env steps (default steps/10; 0: never)",
    )
    train.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")
    train.add_argument("--verbose", type=int, choices=(0, 1, 2), default=0, help="SB3 verbosity (0)")
    train.add_argument(
        "--threads",
        type=_positive_int,
        default=None,
        help="torch threads for training (default: every CPU the process may use)",
    )
    train.add_argument(
        "--tensorboard",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="tensorboard logs in DIR/logs/tensorboard (default: when tensorboard is installed)",
    )
    resume = train.add_mutually_exclusive_group()
    resume.add_argument("--overwrite", action="store_true", help="clear the run directory and start again")
    resume.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted run in --out from its latest checkpoint; options not given are the run's",
    )
    train.set_defaults(handler=_train, command_parser=train)

    evaluate = commands.add_parser(
        "evaluate",
        help="evaluate a trained run against an adversary",
        description="Evaluate DIR/model.zip on whole tasks picked by an adversary; print a table, write JSON.",
    )
    evaluate.add_argument("run_dir", metavar="DIR", type=Path, help="a run directory written by 'train'")
    evaluate.add_argument(
        "--adversary",
        type=str.lower,
        choices=ADVERSARIES,
        default="random",
        help="random, mcts or exhaustive (default random)",
    )
    evaluate.add_argument(
        "--length", type=_positive_int, default=None, help="subtasks per task (default: the paper's for the env)"
    )
    evaluate.add_argument(
        "--episodes",
        type=_positive_int,
        default=None,
        help="episodes (per task for exhaustive; on the found task for mcts) (default: the env's, 100 on Rooms)",
    )
    evaluate.add_argument(
        "--seed",
        type=int,
        default=None,
        help="evaluation seed (default 0; with --best, one the selection did not use: its seed + 1)",
    )
    evaluate.add_argument(
        "--simulations", type=_positive_int, default=None, help="MCTS budget (default: the env's, 1000 on Rooms)"
    )
    evaluate.add_argument("--c", type=_non_negative_float, default=1.414, help="MCTS exploration constant (1.414)")
    evaluate.add_argument("--parallel", type=_positive_int, default=1, help="MCTS simulations run at once (1)")
    evaluate.add_argument(
        "--max-tasks", type=_positive_int, default=10_000, help="refuse exhaustive task spaces larger than this (10000)"
    )
    evaluate.add_argument("--batch-size", type=_positive_int, default=128, help="env copies stepped together (128)")
    evaluate.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean action")
    model = evaluate.add_mutually_exclusive_group()
    model.add_argument("--model", type=Path, default=None, help="model file (default DIR/model.zip)")
    model.add_argument(
        "--best",
        action="store_true",
        help="certify DIR/best_model.zip (the run's most robust evaluation) on a seed its selection did not use",
    )
    evaluate.add_argument(
        "--json", type=Path, default=None, help="result file (default DIR/evaluation_<adversary>.json)"
    )
    evaluate.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    evaluate.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")
    evaluate.set_defaults(handler=_evaluate, command_parser=evaluate)

    plot = commands.add_parser(
        "plot",
        help="plot learning curves of runs",
        description="Plot the paper's three panels from runs' eval.csv, one curve (mean +- std, or the IQM "
        "and its 95%% bootstrap interval) per algorithm.",
    )
    plot.add_argument("runs", metavar="DIR", type=Path, nargs="+", help="run directories (or eval CSV files)")
    plot.add_argument("--out", type=Path, required=True, help="figure file: .png, .pdf or .svg")
    plot.add_argument("--title", default=None, help="figure title")
    plot.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    plot.add_argument(
        "--statistic",
        choices=("mean", "iqm"),
        default="mean",
        help="line and band: mean +- std (default) or the interquartile mean and its 95%% bootstrap interval",
    )
    plot.add_argument("--seed-lines", action="store_true", help="also draw each run's own curve, thin")
    plot.set_defaults(handler=_plot, command_parser=plot)

    reproduce = commands.add_parser(
        "reproduce",
        help="reproduce a paper figure (or a spec file's experiment): sweep, then aggregate",
        description="Train every method x seed of an experiment spec (rooms: Figure 3, f110: Figure 4, "
        "rooms-ablation: Figure 5, or a TOML file) into DIR/runs, skipping finished runs and resuming interrupted "
        "ones, then draw the paper's panels and write DIR/summary.md and DIR/summary.json (docs/reproduce.md).",
    )
    reproduce.add_argument("experiment", metavar="EXPERIMENT", help="rooms, f110, rooms-ablation or a spec .toml")
    reproduce.add_argument(
        "--methods",
        type=lambda text: [name.strip().lower() for name in text.split(",") if name.strip()],
        default=None,
        metavar="LIST",
        help="comma-separated methods of the spec to run (default: all)",
    )
    reproduce.add_argument("--seeds", type=_positive_int, default=None, help="seeds 0..N-1 (default: the spec's)")
    reproduce.add_argument(
        "--scale",
        type=_number(float, 1e-9, "a positive number"),
        default=1.0,
        help="multiply every step budget and evaluation frequency (default 1); hyperparameters stay as they are",
    )
    reproduce.add_argument(
        "--scale-step-hyperparameters",
        action="store_true",
        help="also multiply the spec's step_hyperparameters (warm-ups, AROSAC's iteration length) by --scale: "
        "this changes the algorithms, not only the budget",
    )
    reproduce.add_argument("--backend", choices=("process", "ray"), default="process", help="process (default) or ray")
    reproduce.add_argument("--ray-address", default=None, help="an existing Ray cluster (implies --backend ray)")
    reproduce.add_argument("--workers", type=_positive_int, default=None, help="CPUs used at once (default: all)")
    reproduce.add_argument(
        "--threads",
        type=_positive_int,
        default=None,
        help="CPUs (torch threads) of each run (default: each method's cpus in the spec, 1 in the shipped specs)",
    )
    reproduce.add_argument(
        "--settings",
        choices=("library", "paper", "both"),
        default="library",
        help="library defaults, the authors' training conditions (paper), or both side by side",
    )
    reproduce.add_argument("--out", type=Path, default=None, help="sweep directory (default runs/reproduce-<name>)")
    reproduce.add_argument("--aggregate-only", action="store_true", help="train nothing; aggregate what DIR holds")
    reproduce.set_defaults(handler=_reproduce, command_parser=reproduce)

    render = commands.add_parser(
        "render",
        help="write a rollout video and a still of the options' paths",
        description="Play one task with DIR/model.zip and write its video (.gif or .mp4) and a still of each "
        "option's path (PNG beside it). The task is --task, or the worst one an adversary finds (mcts, "
        "exhaustive), or random picks.",
    )
    render.add_argument("run_dir", metavar="DIR", type=Path, help="a run directory written by 'train'")
    render.add_argument("--out", type=Path, required=True, help="video file: .gif or .mp4")
    render.add_argument("--task", default=None, help="comma-separated subtasks, e.g. left,right,up")
    render.add_argument(
        "--adversary", type=str.lower, choices=ADVERSARIES, default="random", help="without --task (default random)"
    )
    render.add_argument("--length", type=_positive_int, default=None, help="subtasks without --task (paper's)")
    render.add_argument("--seed", type=int, default=0, help="rollout (and search) seed (default 0)")
    render.add_argument("--simulations", type=_positive_int, default=200, help="MCTS budget of the search (200)")
    render.add_argument("--episodes", type=_positive_int, default=10, help="episodes per task in the search (10)")
    render.add_argument("--fps", type=_positive_int, default=None, help="frames per second (the env's)")
    render.add_argument("--still", type=Path, default=None, help="still file (default OUT with _paths.png)")
    render.add_argument("--model", type=Path, default=None, help="model file (default DIR/model.zip)")
    render.add_argument("--overwrite", action="store_true", help="replace existing output files")
    render.set_defaults(handler=_render, command_parser=render)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code (argparse errors exit with 2)."""
    parser = build_parser()
    arguments = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(arguments)
    args.argv = arguments
    try:
        with warnings.catch_warnings():
            # A warning is a line of advice to the user, not a source file and line of ours.
            warnings.showwarning = _show_warning
            return int(args.handler(args) or 0)
    except UsageError as error:
        args.command_parser.error(str(error))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130  # the shell's code for SIGINT; what was done is saved (see robust_options.runs)
    except OSError as error:  # disk full, a read-only folder, a file-size limit: the path, not a traceback
        where = f": {error.filename}" if error.filename else ""
        print(f"robust-options {args.command}: error: {error.strerror or error}{where}", file=sys.stderr)
        return 1
    return 2  # pragma: no cover - subparser.error exits


def _show_warning(message: Warning | str, category: type[Warning], *args: Any, **kwargs: Any) -> None:
    print(f"warning: {message}", file=sys.stderr)


# ---------------------------------------------------------------------------------- commands
def _list(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import robust_options  # noqa: F401

    algorithms = sorted(_algorithms().items())
    width = max(len(name) for name in [*dict(algorithms), *SHORT_ENV_NAMES])  # one column for both tables
    print("algorithms:")
    for name, spec in algorithms:
        print(f"  {name:<{width}} {spec.description}")
    from robust_options.envs.registry import get_env_info

    print("environments (an evaluation's defaults: subtasks per task, episodes, MCTS simulations):")
    id_width = max(len(env_id) for env_id in SHORT_ENV_NAMES.values())
    for short, env_id in SHORT_ENV_NAMES.items():
        info = get_env_info(env_id)
        state = "" if env_id in gym.registry else "  (not registered)"
        budget = (
            ""
            if info is None
            else f" {info.evaluation_task_length:>2} subtasks, {info.evaluation_episodes:>3} episodes, "
            f"{info.mcts_simulations:>4} simulations  {info.description}"
        )
        print(f"  {short:<{width}} {env_id:<{id_width}}{budget}{state}".rstrip())
    return 0


def _write_json(path: Path, data: dict[str, Any]) -> None:
    from robust_options._io import write_json_atomic

    write_json_atomic(path, data)


# The settings train_run's refusals name (their ``field``, dotted keys by their first part) -> the
# options a CLI user typed.
_FIELD_OPTIONS = {
    "out": "--out",
    "env": "ENV",
    "steps": "--steps",
    "tensorboard": "--tensorboard",
    "resume": "--resume",
    "hyperparameters": "--set",
    "env_kwargs": "--env-set",
}


# Settings a resume compares (RunFolderError.differences) -> the options that set them.
_RESUME_OPTIONS = {
    "env_id": "ENV",
    "env_kwargs": "--env-set",
    "algo": "--algo",
    "seed": "--seed",
    "hyperparameters": "--set",
    "eval.freq": "--eval-freq",
    "eval.episodes": "--eval-episodes",
    "eval.length": "--eval-length",
    "eval.adversaries": "--eval-adversaries",
    "eval.seed": "--eval-seed",
    "eval.adversary_kwargs.mcts.n_simulations": "--mcts-simulations",
    "eval.adversary_kwargs.mcts.n_parallel": "--mcts-parallel",
    "checkpoint_freq": "--checkpoint-freq",
}


def _given(args: argparse.Namespace, *options: str) -> bool:
    """Whether the command line names any of ``options`` (``--opt`` or ``--opt=value``)."""
    return any(token == option or token.startswith(option + "=") for token in args.argv for option in options)


def _resume_defaults(args: argparse.Namespace) -> None:
    """``train --out DIR --resume``: every option the command line does not give is the run's (its ``run.json``)."""
    if args.out is None:
        raise UsageError("--resume: name the run folder with --out DIR")
    run = _read_run(args.out)
    evaluation = run.get("eval") or {}
    mcts = (evaluation.get("adversary_kwargs") or {}).get("mcts") or {}
    recorded = {
        ("env", None): run.get("env") or run.get("env_id"),
        ("algo", "--algo"): run.get("algo"),
        ("steps", "--steps"): run.get("steps"),
        ("seed", "--seed"): run.get("seed"),
        ("eval_freq", "--eval-freq"): evaluation.get("freq"),
        ("eval_episodes", "--eval-episodes"): evaluation.get("episodes"),
        ("eval_length", "--eval-length"): evaluation.get("length"),
        ("eval_adversaries", "--eval-adversaries"): evaluation.get("adversaries"),
        ("eval_seed", "--eval-seed"): evaluation.get("seed"),
        ("mcts_simulations", "--mcts-simulations"): mcts.get("n_simulations"),
        ("mcts_parallel", "--mcts-parallel"): mcts.get("n_parallel"),
        ("checkpoint_freq", "--checkpoint-freq"): run.get("checkpoint_freq"),
        ("threads", "--threads"): run.get("torch_threads"),
    }
    for (dest, option), value in recorded.items():
        given = args.env is not None if option is None else _given(args, option)
        if not given and value is not None:
            setattr(args, dest, value)
    # The run's hyperparameters (recorded with the defaults they resolved to) and env kwargs, with
    # any --set / --env-set given on top: only what is given can differ.
    args.overrides = [*(run.get("hyperparameters") or {}).items(), *args.overrides]
    args.env_kwargs = [*(run.get("env_kwargs") or {}).items(), *args.env_kwargs]


def _train(args: argparse.Namespace) -> int:
    from robust_options.runs import train_run

    if args.resume:
        _resume_defaults(args)
    missing = [name for name, value in (("ENV", args.env), ("--algo", args.algo), ("--steps", args.steps)) if not value]
    if missing:
        raise UsageError(f"{', '.join(missing)}: required (or continue a run with --out DIR --resume)")
    config = RunConfig(
        env=args.env,
        algo=args.algo,
        steps=args.steps,
        seed=args.seed,
        env_kwargs=dict(args.env_kwargs),
        hyperparameters=dict(args.overrides),
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        eval_length=args.eval_length,
        eval_adversaries=args.eval_adversaries,
        eval_seed=args.eval_seed,
        mcts_simulations=args.mcts_simulations,
        mcts_parallel=args.mcts_parallel,
        checkpoint_freq=args.checkpoint_freq,
        threads=args.threads,
        progress=args.progress,
        verbose=args.verbose,
        tensorboard=args.tensorboard,
        out=args.out,
        command=["robust-options", *args.argv],
    )
    try:
        train_run(config, resume=args.resume, overwrite=args.overwrite)
    except RunFolderError as error:
        if error.differences:
            raise UsageError(f"--resume: the run in {config.run_dir} was set differently: {_named(error)}") from None
        raise UsageError(_as_option(error)) from None
    except RunConfigError as error:
        raise UsageError(_as_option(error)) from None
    return 0


def _as_option(error: RunConfigError | RunFolderError) -> str:
    """A refusal of train_run's, by the option that sets its field (``--out: ...``); as it is where none does."""
    option = None if error.field is None else _FIELD_OPTIONS.get(error.field.split(".")[0])
    return str(error) if option is None else f"{option}: {error.reason}"


def _named(error: Any) -> str:
    """A resume's differing settings by the options that set them (``--mcts-parallel: the run's 1, asked 4``)."""
    parts = []
    for key, before, after in error.differences:
        option = _RESUME_OPTIONS.get(key)
        if option is None and key.startswith(("hyperparameters.", "env_kwargs.")):
            prefix, _, name = key.partition(".")
            option = f"{_RESUME_OPTIONS[prefix]} {name}"
        parts.append(f"{option or key}: the run's {before!r}, asked {after!r}")
    return "; ".join(parts) + " (leave out an option to keep the run's)"


def _read_run(run_dir: Path) -> dict[str, Any]:
    if run_dir.is_file() and run_dir.suffix == ".zip":
        raise UsageError(
            f"DIR: {run_dir} is a model file; give its run folder and the model: DIR {run_dir.parent} --model {run_dir}"
        )
    path = run_dir / "run.json"
    if not path.is_file():
        raise UsageError(f"DIR: {run_dir} has no run.json (is it a directory written by 'robust-options train'?)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise UsageError(f"DIR: {path} is not valid JSON: {error}") from error


def _print_table(rows: list[tuple[str, str]]) -> None:
    width = max(len(label) for label, _ in rows)
    for label, value in rows:
        print(f"  {label:<{width}}  {value}")


def _run_model(args: argparse.Namespace) -> tuple[dict[str, Any], Any, str, Path]:
    """A run folder's ``run.json``, its algorithm's registry entry, env id and model file (``--model``)."""
    from robust_options.algos.registry import get_algorithm

    run = _read_run(args.run_dir)
    try:
        spec = get_algorithm(run["algo"])
    except (KeyError, ValueError) as error:
        raise UsageError(f"DIR: run.json names no registered algorithm ({error})") from error
    env_id = resolve_env_id(run.get("env_id", ""))
    model_path = args.model or args.run_dir / "model.zip"
    if not model_path.is_file():
        raise UsageError(f"--model: no model file at {model_path}")
    return run, spec, env_id, model_path


def _load_model(spec: Any, model_path: Path) -> Any:
    """``spec.load(model_path)``; a file that is not such a model is a usage error naming ``--model``."""
    try:
        return spec.load(str(model_path))
    except Exception as error:  # SB3 and pickle raise many types for a file that is not a model
        detail = str(error).removeprefix("path: ")
        if isinstance(error, KeyError):  # SB3 indexing an entry the zip lacks: 'policy.optimizer'
            detail = f"it lacks the entry {detail} (the file is incomplete or damaged)"
        raise UsageError(f"--model: could not load {model_path} as a {spec.name} model: {detail}") from None


def _best_model(args: argparse.Namespace) -> None:
    """``--best``: the run's ``best_model.zip`` as ``--model``, and a seed its selection did not use."""
    from robust_options.eval.callbacks import BEST_MODEL, BEST_MODEL_RECORD

    record_path = args.run_dir / BEST_MODEL_RECORD
    if not record_path.is_file():
        raise UsageError(
            f"--best: {args.run_dir} has no {BEST_MODEL_RECORD} (the run kept no best model: no evaluation?)"
        )
    record = json.loads(record_path.read_text())
    selection_seed = int(record["selection_seed"])
    if args.seed is None:
        args.seed = selection_seed + 1
    elif args.seed == selection_seed:
        raise UsageError(
            f"--seed: {args.seed} is the seed that selected the best model; certify it on another "
            f"(default {selection_seed + 1})"
        )
    args.model = args.run_dir / BEST_MODEL
    print(
        f"best model: the one at {record['timesteps']} steps ({record['score']:.3f} success against "
        f"{record['adversary']} at evaluation seed {selection_seed}); certified here on seed {args.seed}"
    )


def _evaluate(args: argparse.Namespace) -> int:
    from robust_options.eval.evaluate import default_task_length, evaluate

    if args.best:
        _best_model(args)
    elif args.seed is None:
        args.seed = 0
    run, spec, env_id, model_path = _run_model(args)
    out = args.json or args.run_dir / _evaluation_name(args.adversary, model_path, args.run_dir)
    if out.is_dir():
        raise UsageError(f"--json: {out} is a directory; name the result file, e.g. {out / 'evaluation.json'}")
    if args.json is not None and out.exists() and not args.overwrite:
        raise UsageError(f"--json: {out} exists; pass --overwrite to replace it")
    _check_writable(out, "--json")  # before the evaluation, which may take hours, not after it
    model = _load_model(spec, model_path)
    length = args.length or default_task_length(env_id)
    mcts: dict[str, Any] = {"c": args.c, "n_parallel": args.parallel}
    if args.simulations is not None:  # else evaluate() searches with the env's budget
        mcts["n_simulations"] = args.simulations
    adversary_kwargs = {"mcts": mcts, "exhaustive": {"max_tasks": args.max_tasks}}.get(args.adversary)
    try:
        result = evaluate(
            model,
            env_id,
            args.adversary,
            length=length,
            n_episodes=args.episodes,
            seed=args.seed,
            deterministic=not args.stochastic,
            env_kwargs=run.get("env_kwargs") or {},
            adversary_kwargs=adversary_kwargs,
            batch_size=args.batch_size,
            progress_bar=args.progress,
        )
    except ValueError as error:
        raise UsageError(str(error)) from error
    print(f"{spec.name} from {model_path}:")
    _print_table(result.summary())
    out.parent.mkdir(parents=True, exist_ok=True)
    _write_json(out, {**result.to_dict(), "algo": spec.name, "model": str(model_path)})
    print(f"result written to {out}")
    return 0


def _check_writable(path: Path, option: str) -> None:
    """``UsageError`` naming ``option`` unless a file can be created beside ``path`` (tried, not guessed:
    permissions say nothing to root, nor of a read-only file system)."""
    import tempfile

    folder = path.parent
    while not folder.exists():
        folder = folder.parent
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise UsageError(f"{option}: cannot write into {folder} ({error.strerror or error})") from None


def _evaluation_name(adversary: str, model_path: Path, run_dir: Path) -> str:
    """``evaluation_<adversary>.json`` for the run's ``model.zip``; else the model's name is added."""
    if model_path.resolve() == (run_dir / "model.zip").resolve():
        return f"evaluation_{adversary}.json"
    return f"evaluation_{adversary}_{model_path.stem}.json"


def _plot(args: argparse.Namespace) -> int:
    from robust_options.eval.plots import plot_learning_curves

    groups: dict[str, list[Path]] = {}
    for path in args.runs:
        if path.is_dir():
            csv_path, run_dir = path / "eval.csv", path
        elif path.is_file() and path.suffix == ".csv":
            csv_path, run_dir = path, path.parent
        else:
            raise UsageError(f"DIR: {path} is neither a run directory nor an eval CSV file")
        if not csv_path.is_file():
            raise UsageError(f"DIR: {run_dir} has no eval.csv (was it trained with --eval-freq 0?)")
        label = _read_run(run_dir).get("algo", run_dir.name) if (run_dir / "run.json").is_file() else run_dir.name
        groups.setdefault(str(label), []).append(csv_path)
    if args.out.exists() and not args.overwrite:
        raise UsageError(f"--out: {args.out} exists; pass --overwrite to replace it")
    _check_writable(args.out, "--out")
    try:
        out = plot_learning_curves(
            groups, args.out, title=args.title, statistic=args.statistic, seed_lines=args.seed_lines
        )
    except ValueError as error:
        raise UsageError(str(error)) from error
    counts = ", ".join(f"{label} ({len(paths)} runs)" for label, paths in groups.items())
    print(f"plotted {counts} to {out}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from robust_options.experiments import reproduce

    backend = "ray" if args.ray_address else args.backend
    try:
        result, summary = reproduce(
            args.experiment,
            args.out,
            methods=args.methods,
            seeds=args.seeds,
            scale=args.scale,
            settings=args.settings,
            backend=backend,
            workers=args.workers,
            ray_address=args.ray_address,
            train=not args.aggregate_only,
            command=["robust-options", *args.argv],
            scale_step_hyperparameters=args.scale_step_hyperparameters,
            threads=args.threads,
        )
    except (ValueError, RuntimeError, ImportError) as error:
        raise UsageError(str(error)) from error
    except KeyboardInterrupt:
        print("interrupted: the runs in flight saved their state; run the same command again to resume them")
        return 130
    for name, failure in result.errors.items():
        print(f"{name} failed:\n{failure}", file=sys.stderr)
    print(f"summary: {Path(summary['out']) / 'summary.md'}")
    return 0 if result.ok else 1


def _render(args: argparse.Namespace) -> int:
    from robust_options.eval.evaluate import default_task_length, evaluate
    from robust_options.eval.render import STILL_FORMATS, VIDEO_FORMATS, plot_option_paths, record_rollout, write_video

    run, spec, env_id, model_path = _run_model(args)
    env_kwargs = run.get("env_kwargs") or {}
    still = args.still or args.out.with_name(f"{args.out.stem}_paths.png")
    # What the names must be before whether they exist: a wrong suffix is the first thing to hear.
    for path, flag, formats in ((args.out, "--out", VIDEO_FORMATS), (still, "--still", STILL_FORMATS)):
        if path.suffix.lower() not in formats:
            raise UsageError(f"{flag}: {path.name!r} must end in one of {', '.join(formats)}")
    for path, flag in ((args.out, "--out"), (still, "--still")):
        if path.exists() and not args.overwrite:
            raise UsageError(f"{flag}: {path} exists (pass --overwrite to replace it)")
    model = _load_model(spec, model_path)
    task = None if args.task is None else [name.strip() for name in args.task.split(",") if name.strip()]
    try:
        if task is None and args.adversary != "random":
            found = evaluate(
                model,
                env_id,
                args.adversary,
                length=args.length or default_task_length(env_id),
                n_episodes=args.episodes,
                seed=args.seed,
                env_kwargs=env_kwargs,
                adversary_kwargs={"n_simulations": args.simulations} if args.adversary == "mcts" else None,
                progress_bar=False,
            )
            task = list(found.worst_task or ())
            print(f"{args.adversary} adversary's task: {' -> '.join(task)} (success rate {found.success_rate:.3f})")
        length = None if task is not None else args.length or default_task_length(env_id)
        rollout = record_rollout(model, env_id, task, length=length, seed=args.seed, env_kwargs=env_kwargs)
        video = write_video(rollout.frames, args.out, fps=args.fps or rollout.fps, overwrite=args.overwrite)
        picture = plot_option_paths(rollout, still, overwrite=args.overwrite)
    except ValueError as error:
        raise UsageError(str(error)) from error
    planned = task or rollout.subtasks
    outcome = "completed" if rollout.success else f"{rollout.subtasks_completed} of {len(planned)} subtasks completed"
    print(f"{' -> '.join(planned)}: {outcome} in {rollout.steps} steps")
    print(f"video written to {video}; paths written to {picture}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
