"""Sweeps: every (method, settings, seed) of a spec as one run folder, trained on processes or Ray.

:func:`plan` turns a spec and the command line's choices into :class:`PlannedRun` s, each an
ordinary run folder ``DIR/runs/<method>[-paper]/seed<k>`` of the run layer
(:mod:`robust_options.runs`, what ``robust-options train`` runs). :func:`run_sweep` trains those that are not finished:

- ``backend="process"``: each run in its own Python process (``python -m
  robust_options.experiments._worker``), at most ``workers`` CPUs in use at once (a run uses its
  method's ``cpus``); its output goes to ``DIR/logs/``.
- ``backend="ray"``: each run one Ray task with ``num_cpus`` set to its method's ``cpus``, on a
  local Ray (``workers`` CPUs) or an existing cluster (``ray_address``). On a cluster, ``DIR`` must
  be a path every node reads and writes (a shared file system), and robust-options must be
  installed on every node.

Both run the same function, :func:`execute_run`, with torch's threads set to the run's ``cpus``,
so the same seeds give the same run folders on either backend. It looks at the folder itself: a
finished run is returned as it is, never trained again; an interrupted one (stopped by Ctrl-C,
or whose process died) is resumed from its latest checkpoint (exactly: see
:mod:`robust_options.runs`), or started again if it died before its first checkpoint; an absent
one is trained afresh. A second sweep into the same ``DIR`` thus trains only what is missing. A
lock file (``DIR/.sweep.lock``) keeps two sweeps from training into one ``DIR`` at once.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from robust_options._io import LockHeldError, exclusive_lock, json_data, write_json_atomic
from robust_options._validation import MAX_SEEDS, MAX_STEPS, positive, positive_int
from robust_options.experiments.spec import SETTINGS, ExperimentSpec, MethodSpec

__all__ = [
    "BACKENDS",
    "PlannedRun",
    "SweepResult",
    "execute_run",
    "plan",
    "run_sweep",
    "write_manifest",
]

BACKENDS = ("process", "ray")
MANIFEST = "sweep.json"
SWEEP_LOCK = ".sweep.lock"


@dataclass(frozen=True)
class PlannedRun:
    """One run of a sweep.

    Attributes:
        method: the spec's method name; ``settings``: ``"library"`` or ``"paper"``.
        key: the method's folder under ``DIR/runs`` (``<method>``, or ``<method>-paper`` for a
            method whose paper table changes something, under the paper settings).
        label: the legend's name (``"ROSAC"``, ``"ROSAC (paper settings)"``).
        algo, seed, cpus: the registered algorithm, the seed and the CPUs the run uses.
        config: the run layer's ``RunConfig`` fields, as plain JSON values.
    """

    method: str
    settings: str
    key: str
    label: str
    algo: str
    seed: int
    cpus: int
    config: dict[str, Any]

    @property
    def out(self) -> Path:
        """The run folder."""
        return Path(self.config["out"])

    @property
    def name(self) -> str:
        """``<key>/seed<k>``, the run's name in messages and logs."""
        return f"{self.key}/seed{self.seed}"


@dataclass
class SweepResult:
    """What a sweep did: run name -> ``"skipped"`` (already finished), ``"trained"``, ``"resumed"``,
    ``"restarted"``, ``"failed"`` or ``"interrupted"``; ``errors``: run name -> the failure's last lines."""

    outcomes: dict[str, str] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Every run finished (now or before)."""
        return all(outcome in ("skipped", "trained", "resumed", "restarted") for outcome in self.outcomes.values())


# ---------------------------------------------------------------------------------- planning
def _scaled(value: int, scale: float) -> int:
    """``value`` steps times ``scale``, at least 1; ``ValueError`` past :data:`MAX_STEPS`."""
    scaled = value * scale
    if not scaled <= MAX_STEPS:
        raise ValueError(f"scale: {scale:g} times {value:,} steps is above the {MAX_STEPS:,} steps a run may take")
    return max(1, round(scaled))


def _registry_algorithm(algo: str) -> Any:
    """The registry's :class:`~robust_options.algos.registry.AlgorithmSpec` of ``algo`` (imported here:
    planning a sweep needs no torch until it looks an algorithm up)."""
    from robust_options.algos.registry import get_algorithm

    return get_algorithm(algo)


def _registry_defaults(algo: str, env_id: str) -> dict[str, Any]:
    """The hyperparameters the registry gives ``algo`` on ``env_id`` (what ``run.json`` records beside the plan's)."""
    return _registry_algorithm(algo).hyperparameters(env_id)


def _hyperparameters(
    spec: ExperimentSpec, method: MethodSpec, settings: str, scale: float, scale_step_hyperparameters: bool
) -> dict[str, Any]:
    values = dict(method.hyperparameters)
    if settings == "paper":
        values.update(method.paper)
    if scale_step_hyperparameters and scale != 1.0:
        for name in spec.step_hyperparameters:
            value = values.get(name, _registry_algorithm(method.algo).default_value(spec.env_id, name))
            if isinstance(value, int) and not isinstance(value, bool) and value > 0:
                values[name] = _scaled(value, scale)
    return values


def plan(
    spec: ExperimentSpec,
    out: str | Path,
    *,
    methods: Sequence[str] | None = None,
    seeds: int | None = None,
    scale: float = 1.0,
    settings: str = "library",
    command: Sequence[str] | None = None,
    scale_step_hyperparameters: bool = False,
    threads: int | None = None,
) -> list[PlannedRun]:
    """The runs of ``spec`` in ``out``, seed-major (every method's seed 0 first), checked against the registry.

    Args:
        spec: the experiment (:func:`~robust_options.experiments.load_spec`).
        out: the sweep's directory; run folders go to ``out/runs/<key>/seed<k>``.
        methods: the spec's methods to run (default: all of them).
        seeds: how many seeds (``0 .. seeds-1``; default: the spec's).
        scale: multiplies every step budget, the evaluation and checkpoint frequencies and the
            summary's budgets (for a quick look, or a longer run); the algorithms' hyperparameters
            stay the settings' own.
        settings: ``"library"``, ``"paper"`` (the authors' training conditions, from each method's
            paper table) or ``"both"`` (every method with a paper table in both settings).
        command: the command line recorded in each run's ``run.json``.
        scale_step_hyperparameters: also multiply the spec's ``step_hyperparameters`` (hyperparameters
            counted in env steps: warm-ups, AROSAC's iteration length) by ``scale``. This changes the
            algorithms, not only the budget (fewer random steps, more and shorter iterations).
        threads: the CPUs (torch threads) of every run, in place of each method's ``cpus``.
    """
    if settings not in SETTINGS:
        raise ValueError(f"settings must be one of {SETTINGS}, got {settings!r}")
    positive(scale, "scale")
    positive_int(seeds, "seeds", maximum=MAX_SEEDS, allow_none=True)
    positive_int(threads, "threads", allow_none=True)
    chosen = spec.check_methods(methods, settings=settings)
    out = Path(out)
    evaluation = spec.evaluation
    runs = []
    for seed in range(spec.seeds if seeds is None else seeds):
        for method in chosen:
            cpus = threads or method.cpus
            variants = ["library", "paper"] if settings == "both" else [settings]
            if not method.paper:
                variants = ["library"]  # the paper's conditions are the library's: one run serves both
            for variant in variants:
                key = method.name if variant == "library" else f"{method.name}-paper"
                label = method.label if variant == "library" else f"{method.label} (paper settings)"
                steps = _scaled(method.steps or spec.steps, scale)
                checkpoint_freq = evaluation.checkpoint_freq
                config = dict(
                    env=spec.env_id,
                    env_kwargs=dict(spec.env_kwargs),
                    algo=method.algo,
                    steps=steps,
                    seed=seed,
                    hyperparameters=_hyperparameters(spec, method, variant, scale, scale_step_hyperparameters),
                    eval_freq=_scaled(evaluation.freq, scale),
                    eval_episodes=evaluation.episodes,
                    eval_length=evaluation.length,
                    eval_adversaries=list(evaluation.adversaries),
                    eval_seed=evaluation.seed,
                    mcts_simulations=evaluation.mcts_simulations,
                    mcts_parallel=evaluation.mcts_parallel,
                    checkpoint_freq=None if checkpoint_freq is None else _scaled(checkpoint_freq, scale),
                    threads=cpus,
                    progress=False,
                    verbose=0,
                    tensorboard=None,
                    out=str(out / "runs" / key / f"seed{seed}"),
                    command=list(command or ["robust-options", "reproduce", spec.name]),
                )
                runs.append(PlannedRun(method.name, variant, key, label, method.algo, seed, cpus, config))
    return runs


def check_finished(run: PlannedRun) -> None:
    """Refuse a finished run folder that holds a different run than planned (``ValueError``).

    A sweep never trains a finished run again; if the folder's ``run.json`` disagrees with the
    plan (another ``--scale``, seed, algorithm or hyperparameter), it says so instead of mixing it in.
    """
    record = json.loads((run.out / "run.json").read_text())
    differences = []
    for name, recorded in (("algo", record.get("algo")), ("seed", record.get("seed")), ("steps", record.get("steps"))):
        if recorded is not None and str(recorded).lower() != str(run.config[name]).lower():
            differences.append(f"{name} {recorded!r} (the plan: {run.config[name]!r})")
    recorded_hyperparameters = record.get("hyperparameters") or {}
    planned = dict(run.config["hyperparameters"])
    # run.json holds the values the run was built with, the registry's defaults among them: one the
    # plan leaves to its default (a warm-up --scale-step-hyperparameters once scaled) is compared too.
    defaults = _registry_defaults(run.algo, run.config["env"])
    for name in recorded_hyperparameters.keys() - planned.keys():
        if name in defaults:
            planned[name] = defaults[name]
    for name, value in planned.items():
        if name in recorded_hyperparameters and recorded_hyperparameters[name] != json_data(value):
            differences.append(f"{name}={recorded_hyperparameters[name]!r} (the plan: {value!r})")
    if differences:
        raise ValueError(
            f"{run.out} holds a finished run that differs from this sweep's: {', '.join(differences)}; "
            f"use another --out (or move the folder away)"
        )


# ---------------------------------------------------------------------------------- one run
def execute_run(config: dict[str, Any]) -> dict[str, Any]:
    """Bring the run folder of ``config`` to a finished run; return ``{"outcome": ..., "status": ...}``.

    Finished: nothing is trained (``"skipped"``). Interrupted: resumed from its latest checkpoint
    (``"resumed"``), or trained again from the start if it has none (``"restarted"``: it died
    before its first checkpoint, so nothing could be continued). Absent: trained (``"trained"``).
    A run another process is training (``"running"``) raises ``RunFolderError``. torch's threads
    are set to ``config["threads"]`` first, the same on every backend.
    """
    import torch

    from robust_options import runs as run_layer

    if config.get("threads"):
        torch.set_num_threads(int(config["threads"]))
    fields = dict(config)
    fields["out"] = Path(fields["out"])
    run_config = run_layer.RunConfig(**fields)
    status = run_layer.run_status(run_config.run_dir)
    if status == "finished":
        return {"outcome": "skipped", "status": status}
    resume = restart = False
    if status == "interrupted":
        resume = run_layer.latest_checkpoint(run_config.run_dir) is not None
        restart = not resume
    record = run_layer.train_run(run_config, resume=resume, overwrite=restart, log=print)
    outcome = "resumed" if resume else "restarted" if restart else "trained"
    return {"outcome": outcome, "status": record.get("status", "finished")}


# ---------------------------------------------------------------------------------- sweeps
@contextlib.contextmanager
def _sweep_lock(out: Path) -> Iterator[None]:
    """Hold ``DIR/.sweep.lock`` while a sweep trains into ``DIR`` (:func:`robust_options._io.exclusive_lock`, as a
    run folder's lock): the operating system drops it when the sweep's process ends, however it ends, so no
    stale lock is left to clear. ``RuntimeError`` if another sweep holds it."""
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as held:
        try:
            held.enter_context(exclusive_lock(out / SWEEP_LOCK))
        except LockHeldError:
            raise RuntimeError(f"{out}: another sweep is training into this directory") from None
        yield


def read_manifest(path: Path) -> dict[str, Any]:
    """A sweep's ``sweep.json``; ``ValueError`` naming it unless it is a manifest (an object with ``runs``)."""
    try:
        manifest = json.loads(path.read_text())
    except ValueError as error:
        raise ValueError(f"out: {path} is not readable JSON ({error})") from None
    runs = manifest.get("runs") if isinstance(manifest, dict) else None
    if not isinstance(runs, list) or not all(isinstance(run, dict) and "folder" in run for run in runs):
        raise ValueError(f"out: {path} is not a sweep manifest (a JSON object whose 'runs' list the run folders)")
    return manifest


def write_manifest(spec: ExperimentSpec, runs: Sequence[PlannedRun], out: str | Path, **details: Any) -> Path:
    """Write ``out/sweep.json``: the spec, the runs (method, settings, label, seed, folder) and ``details``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = {
        "experiment": spec.name,
        "title": spec.title,
        "env_id": spec.env_id,
        "spec_path": str(spec.path),
        "spec": spec.path.read_text() if spec.path else None,
        "budgets": list(spec.budgets),
        **details,
    }
    planned = [
        {
            "method": run.method,
            "settings": run.settings,
            "key": run.key,
            "label": run.label,
            "algo": run.algo,
            "seed": run.seed,
            "folder": os.path.relpath(run.out, out),
            "steps": run.config["steps"],
        }
        for run in runs
    ]
    # Runs of earlier sweeps into this directory (other --methods or --seeds) stay in the summary.
    path = out / MANIFEST
    folders = {entry["folder"] for entry in planned}
    earlier = read_manifest(path)["runs"] if path.is_file() else []
    kept = [entry for entry in earlier if entry["folder"] not in folders and (out / entry["folder"]).is_dir()]
    manifest["runs"] = kept + planned
    write_json_atomic(path, manifest)
    return path


def run_sweep(
    runs: Sequence[PlannedRun],
    out: str | Path,
    *,
    backend: str = "process",
    workers: int | None = None,
    ray_address: str | None = None,
    echo: Callable[[str], None] | None = print,
) -> SweepResult:
    """Train every run of ``runs`` that is not finished; see the module docstring.

    Args:
        runs: from :func:`plan`.
        out: the sweep's directory (its lock and ``logs/`` live there).
        backend: ``"process"`` or ``"ray"``.
        workers: CPUs to use at once (default: this machine's CPUs; with ``ray_address``, ignored:
            the cluster's CPUs decide).
        ray_address: an existing Ray cluster (``"auto"`` or ``"ray://host:10001"``); ``None``
            starts a local Ray with ``workers`` CPUs.
        echo: where progress lines go (``None``: nowhere).

    A Ctrl-C interrupts every run in flight (each saves its model and writes ``"interrupted"``,
    so the next sweep resumes it) and is raised again once they have stopped.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    positive_int(workers, "workers", allow_none=True)
    if ray_address is not None and backend != "ray":
        raise ValueError("ray_address is only for backend='ray'")
    say = echo or (lambda line: None)
    out = Path(out)
    result = SweepResult()
    pending = []
    from robust_options.runs import run_status

    for run in runs:
        status = run_status(run.out)
        if status == "finished":
            check_finished(run)
            result.outcomes[run.name] = "skipped"
        else:
            pending.append(run)
    if runs:
        say(f"{len(runs) - len(pending)} of {len(runs)} runs already finished; {len(pending)} to train")
    if not pending:
        return result
    with _sweep_lock(out):
        if backend == "process":
            _run_processes(pending, out, workers or os.cpu_count() or 1, result, say)
        else:
            _run_ray(pending, workers, ray_address, result, say)
    return result


def _log_tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _run_processes(runs: Sequence[PlannedRun], out: Path, workers: int, result: SweepResult, say: Callable) -> None:
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    queue = list(runs)
    active: dict[str, tuple[subprocess.Popen, PlannedRun, Path, int]] = {}
    in_use = 0
    try:
        while queue or active:
            while queue and (not active or in_use + min(queue[0].cpus, workers) <= workers):
                run = queue.pop(0)
                cpus = min(run.cpus, workers)
                config_path = logs / f"{run.key}_seed{run.seed}.json"
                write_json_atomic(config_path, run.config)
                log_path = logs / f"{run.key}_seed{run.seed}.log"
                environment = dict(os.environ, OMP_NUM_THREADS=str(cpus), MKL_NUM_THREADS=str(cpus))
                with log_path.open("a") as log:
                    process = subprocess.Popen(
                        [sys.executable, "-m", "robust_options.experiments._worker", str(config_path)],
                        stdout=log,
                        stderr=subprocess.STDOUT,
                        env=environment,
                        start_new_session=True,  # a terminal's Ctrl-C reaches each run once, from here
                    )
                active[run.name] = (process, run, log_path, cpus)
                in_use += cpus
                say(f"started {run.name} (process {process.pid}, {cpus} CPU)")
            time.sleep(0.2)
            for name, (process, _run, log_path, cpus) in list(active.items()):
                code = process.poll()
                if code is None:
                    continue
                del active[name]
                in_use -= cpus
                outcome = _worker_outcome(log_path) if code == 0 else ("interrupted" if code == 130 else "failed")
                result.outcomes[name] = outcome
                if outcome == "failed":
                    result.errors[name] = _log_tail(log_path)
                say(f"{outcome} {name}" + (f" (exit {code}; log: {log_path})" if code else ""))
    except KeyboardInterrupt:
        for process, *_ in active.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for name, (process, *_rest) in active.items():
            try:
                process.wait(timeout=300)
            except subprocess.TimeoutExpired:
                process.kill()
            result.outcomes[name] = "interrupted"
        raise


def _worker_outcome(log_path: Path) -> str:
    """The outcome line the worker printed last (``outcome: trained``)."""
    for line in reversed(_log_tail(log_path, 50).splitlines()):
        if line.startswith("outcome: "):
            return line.split(": ", 1)[1].strip()
    return "trained"


def _ray_task(config: dict[str, Any]) -> dict[str, Any]:
    return execute_run(config)


def _run_ray(
    runs: Sequence[PlannedRun], workers: int | None, address: str | None, result: SweepResult, say: Callable
) -> None:
    try:
        import ray
    except ImportError as error:
        raise ImportError("backend='ray' needs Ray: pip install 'robust-options[ray]'") from error
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        # max_retries=0: a run that dies is reported, not silently retried (a rerun resumes it).
        task = ray.remote(_ray_task)
        references = {}
        for run in runs:
            reference = task.options(num_cpus=run.cpus, max_retries=0, name=run.name).remote(run.config)
            references[reference] = run
        say(f"submitted {len(runs)} Ray tasks")
        remaining = list(references)
        try:
            while remaining:
                done, remaining = ray.wait(remaining, num_returns=1)
                run = references[done[0]]
                try:
                    outcome = ray.get(done[0])["outcome"]
                except (ray.exceptions.RayTaskError, ray.exceptions.WorkerCrashedError) as error:
                    outcome = "failed"
                    result.errors[run.name] = str(error)[-2000:]
                except ray.exceptions.TaskCancelledError:
                    outcome = "interrupted"
                result.outcomes[run.name] = outcome
                say(f"{outcome} {run.name}")
        except KeyboardInterrupt:
            for reference in remaining:
                ray.cancel(reference)  # a KeyboardInterrupt inside the task: the run saves and stops
            for reference in remaining:
                try:
                    ray.get(reference)
                except Exception:  # each run records its own state in its run.json
                    pass
                result.outcomes[references[reference].name] = "interrupted"
            raise
    finally:
        if started_here:
            ray.shutdown()


def planned_as_dict(run: PlannedRun) -> dict[str, Any]:
    """A :class:`PlannedRun` as plain JSON values."""
    return asdict(run)
