"""Where the per-subtask trainings of an AROSAC iteration run: in-process, local processes, or Ray.

Every backend runs the same :class:`SubtaskWorker`: a long-lived holder of some subtasks'
:class:`~robust_options.algos.arosac.subtask_training.SubtaskTrainer` (one SB3 SAC, replay buffer
included, per subtask). Subtask ``k`` always lives on worker ``k % n_workers``, so its replay
buffer and optimiser state stay where they are for the whole run and are never shipped. What
travels:

* once, at start: the env factory, the trainer settings, the policy shape and each subtask's
  initial weights;
* in, each iteration: the iteration's per-subtask seeds, the frozen value estimate (actors and
  target critics as numpy arrays, sent once per worker) and only the initial states added to D
  since the worker last heard;
* out, each iteration: each subtask's new weights, its entropy coefficient, its step count and
  episode counters.

Same seed, same result, whatever the backend and the number of workers: a trainer reseeds
everything from its (seed, iteration, subtask) seed before each iteration, runs single-threaded,
and depends on nothing else in its process.

Backends:

* ``"process"`` (default): one ``concurrent.futures.ProcessPoolExecutor`` with a single process
  per worker (``spawn`` context, ``torch.set_num_threads(1)``), so a worker's state stays in its
  process between calls. Scripts that use it must guard their entry point with
  ``if __name__ == "__main__":`` (``spawn`` re-imports the main module).
* ``"ray"``: one Ray actor (``num_cpus=1``) per worker; connects to the running Ray cluster
  (``ray.init(address=...)``, or the one already initialised) or starts a local one. The nodes
  need ``robust-options`` installed (or a ``runtime_env`` given to ``ray.init`` beforehand).
* ``"sequential"``: the workers in the calling process, one after another (debugging, tests);
  the caller's random generators and torch thread count are restored after each call.
"""

from __future__ import annotations

import abc
import contextlib
import multiprocessing
import os
import random
import threading
import time
import warnings
import weakref
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from robust_options._validation import positive_int
from robust_options.algos.arosac.subtask_training import (
    FrozenValue,
    PolicySpec,
    SubtaskTrainer,
    SubtaskWeights,
    TrainerConfig,
    TrainResult,
)

__all__ = ["BACKENDS", "Backend", "ProcessBackend", "RayBackend", "SequentialBackend", "SubtaskWorker", "make_backend"]

BACKENDS = ("process", "ray", "sequential")


class SubtaskWorker:
    """Holds the trainers of some subtasks and trains them, in index order, one iteration at a time.

    Args:
        env_factory: builds the multi-task env (once per subtask).
        config: the trainers' settings.
        policy_spec: the shape of the policy (to rebuild the frozen value estimate).
        initial_weights: subtask index -> its initial weights.
        seeds: subtask index -> the seed of its SAC's construction.
        resume: subtask index -> ``(entropy coefficient, training state)`` to continue from (a
            loaded or restarted model); missing subtasks start afresh.
    """

    def __init__(
        self,
        env_factory: Callable[[], gym.Env],
        config: TrainerConfig,
        policy_spec: PolicySpec,
        initial_weights: Mapping[int, SubtaskWeights],
        seeds: Mapping[int, int],
        resume: Mapping[int, tuple[float | None, Mapping[str, Any] | None]] | None = None,
    ) -> None:
        self.value = FrozenValue(policy_spec) if config.bonus == "robust" else None
        resume = resume or {}
        self.trainers = {
            k: SubtaskTrainer(
                env_factory, k, config, initial_weights[k], self.value, seeds[k], *resume.get(k, (None, None))
            )
            for k in sorted(initial_weights)
        }

    def subtasks(self) -> list[int]:
        """The subtasks this worker trains."""
        return list(self.trainers)

    def train_iteration(
        self,
        steps: int,
        seeds: Mapping[int, int],
        value: Mapping[str, Any] | None,
        new_initial_states: Mapping[int, Sequence[Any]],
        learning_rate: float | None = None,
        ent_coef: float | None = None,
    ) -> dict[int, TrainResult]:
        """Train each held subtask for ``steps`` SAC steps on its subtask MDP; return the results."""
        if self.value is not None:
            if value is None:
                raise ValueError("value: the robust bonus needs the frozen value estimate every iteration")
            self.value.load(value)
        return {
            k: trainer.train_iteration(steps, seeds[k], new_initial_states.get(k, ()), learning_rate, ent_coef)
            for k, trainer in self.trainers.items()
        }

    def replay_buffers(self) -> dict[int, Any]:
        """Each held subtask's replay buffer (SB3's, on the CPU)."""
        return {k: trainer.model.replay_buffer for k, trainer in self.trainers.items()}

    def set_replay_buffers(self, buffers: Mapping[int, Any]) -> None:
        """Give each held subtask the replay buffer ``buffers[k]`` (a saved one, to continue training)."""
        for k, trainer in self.trainers.items():
            if k in buffers:
                trainer.model.replay_buffer = buffers[k]

    def close(self) -> None:
        """Close the trainers' envs."""
        for trainer in self.trainers.values():
            trainer.close()


def assign_subtasks(num_subtasks: int, n_workers: int) -> list[list[int]]:
    """Subtask ``k`` goes to worker ``k % n_workers``; workers that would get none are dropped."""
    workers = [list(range(w, num_subtasks, n_workers)) for w in range(n_workers)]
    return [subtasks for subtasks in workers if subtasks]


class Backend(abc.ABC):
    """Runs the workers of one AROSAC model; see the module docstring.

    Subclasses implement :meth:`_start_workers`, :meth:`_invoke` and :meth:`_stop_workers`.
    """

    name = "backend"

    def __init__(self, n_workers: int) -> None:
        self.n_workers = positive_int(n_workers, "n_workers")
        self.assignment: list[list[int]] = []
        self._sent_states: list[int] = []
        self.started = False

    def start(
        self,
        env_factory: Callable[[], gym.Env],
        config: TrainerConfig,
        policy_spec: PolicySpec,
        initial_weights: Sequence[SubtaskWeights],
        seeds: Sequence[int],
        resume: Sequence[tuple[float | None, Mapping[str, Any] | None]] | None = None,
    ) -> None:
        """Start the workers, each with its subtasks' initial weights (and what to ``resume`` from)."""
        if self.started:
            raise RuntimeError("the backend's workers are already running")
        self.assignment = assign_subtasks(len(initial_weights), self.n_workers)
        self._sent_states = [0] * len(initial_weights)
        self._start_workers(
            [
                (
                    env_factory,
                    config,
                    policy_spec,
                    {k: initial_weights[k] for k in group},
                    {k: seeds[k] for k in group},
                    {k: resume[k] for k in group} if resume is not None else None,
                )
                for group in self.assignment
            ]
        )
        self.started = True

    def train_iteration(
        self,
        steps: int,
        seeds: Sequence[int],
        value: Mapping[str, Any] | None,
        initial_states: Sequence[Sequence[Any]],
        learning_rate: float | None = None,
        ent_coef: float | None = None,
    ) -> list[TrainResult]:
        """Train every subtask for one iteration; ``initial_states`` is the whole D (only its news travel).

        ``learning_rate`` and ``ent_coef`` (``None``: unchanged) hold for this iteration's SAC steps.
        """
        if not self.started:
            raise RuntimeError("start() the backend before training")
        news = {k: list(states[self._sent_states[k] :]) for k, states in enumerate(initial_states)}
        calls = [
            (
                steps,
                {k: int(seeds[k]) for k in group},
                value,
                {k: news[k] for k in group if news[k]},
                learning_rate,
                ent_coef,
            )
            for group in self.assignment
        ]
        results: dict[int, TrainResult] = {}
        for group_results in self._call(calls):
            results.update(group_results)
        for k, states in enumerate(initial_states):
            self._sent_states[k] = len(states)
        return [results[k] for k in sorted(results)]

    def replay_buffers(self) -> list[Any]:
        """Every subtask's replay buffer, in subtask order (copied out of the workers)."""
        buffers: dict[int, Any] = {}
        for group in self._invoke("replay_buffers", [() for _ in self.assignment]):
            buffers.update(group)
        return [buffers[k] for k in sorted(buffers)]

    def set_replay_buffers(self, buffers: Sequence[Any]) -> None:
        """Replace every subtask's replay buffer (``buffers[k]`` for subtask ``k``)."""
        self._invoke("set_replay_buffers", [({k: buffers[k] for k in group},) for group in self.assignment])

    def close(self) -> None:
        """Stop the workers (their replay buffers go with them)."""
        if self.started:
            self._stop_workers()
        self.started = False

    @abc.abstractmethod
    def _start_workers(self, arguments: list[tuple[Any, ...]]) -> None:
        """Create one worker per entry, ``SubtaskWorker(*entry)``."""

    def _call(self, arguments: list[tuple[Any, ...]]) -> list[dict[int, TrainResult]]:
        """``worker.train_iteration(*arguments[w])`` on every worker ``w``, in parallel; results in order."""
        return self._invoke("train_iteration", arguments)

    @abc.abstractmethod
    def _invoke(self, method: str, arguments: list[tuple[Any, ...]]) -> list[Any]:
        """``getattr(worker, method)(*arguments[w])`` on every worker ``w``, in parallel; results in order."""

    @abc.abstractmethod
    def _stop_workers(self) -> None:
        """Stop every worker."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_workers={self.n_workers}, started={self.started})"


# --------------------------------------------------------------------------------------------
# In-process.
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _isolated_randomness() -> Iterator[None]:
    """Run single-threaded and give the caller back its Python, numpy and torch generators afterwards."""
    # SB3 seeds the legacy global generators, so those are the ones to give back.
    python_state, numpy_state = random.getstate(), np.random.get_state()  # noqa: NPY002
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        with th.random.fork_rng(devices=[]):
            yield
    finally:
        th.set_num_threads(threads)
        random.setstate(python_state)
        np.random.set_state(numpy_state)  # noqa: NPY002


class SequentialBackend(Backend):
    """The workers in the calling process, run one after another (for debugging and tests)."""

    name = "sequential"

    def _start_workers(self, arguments: list[tuple[Any, ...]]) -> None:
        with _isolated_randomness():
            self.workers = [SubtaskWorker(*entry) for entry in arguments]

    def _invoke(self, method: str, arguments: list[tuple[Any, ...]]) -> list[Any]:
        with _isolated_randomness():
            return [getattr(worker, method)(*entry) for worker, entry in zip(self.workers, arguments)]

    def _stop_workers(self) -> None:
        for worker in self.workers:
            worker.close()
        self.workers = []


# --------------------------------------------------------------------------------------------
# Local processes.
# --------------------------------------------------------------------------------------------

_PROCESS_WORKER: SubtaskWorker | None = None


def _initialise_process(parent: int | None = None) -> None:
    # Small networks on contended threads run many times slower than on one; one process, one thread.
    th.set_num_threads(1)
    import robust_options  # noqa: F401  (registers the envs for gym.make in this process)

    if parent is not None:
        threading.Thread(target=_exit_when_gone, args=(parent,), name="parent-watch", daemon=True).start()


def _exit_when_gone(parent: int, every: float = 1.0) -> None:
    """End this worker once the training process ``parent`` is gone, however it ended.

    An idle worker waits on its call queue, whose writing end it holds itself (the queue is pickled
    to it whole), so a parent killed with SIGKILL never closes it: without this the worker (about
    300 MB) would wait for ever.
    """
    while True:
        time.sleep(every)
        try:
            os.kill(parent, 0)  # signal 0: only asks whether the process exists
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:  # the pid was reused by another user's process: ours is gone
            os._exit(1)


def _process_start(*entry: Any) -> list[int]:
    global _PROCESS_WORKER
    _PROCESS_WORKER = SubtaskWorker(*entry)
    return _PROCESS_WORKER.subtasks()


def _process_invoke(method: str, *entry: Any) -> Any:
    if _PROCESS_WORKER is None:
        raise RuntimeError("this worker process was never started")
    return getattr(_PROCESS_WORKER, method)(*entry)


def _process_stop() -> None:
    global _PROCESS_WORKER
    if _PROCESS_WORKER is not None:
        _PROCESS_WORKER.close()
        _PROCESS_WORKER = None


def _shutdown_executors(executors: list[ProcessPoolExecutor]) -> None:
    for executor in executors:
        executor.shutdown(wait=True, cancel_futures=True)


class ProcessBackend(Backend):
    """One single-process ``ProcessPoolExecutor`` per worker, so each worker keeps its state.

    Args:
        n_workers: the number of worker processes.
        start_method: ``"spawn"`` (default) or ``"forkserver"``; ``"fork"`` is refused (torch's
            threads do not survive it).
    """

    name = "process"

    def __init__(self, n_workers: int, start_method: str = "spawn") -> None:
        super().__init__(n_workers)
        if start_method not in ("spawn", "forkserver"):
            raise ValueError(f"start_method must be 'spawn' or 'forkserver', got {start_method!r}")
        self.start_method = start_method
        self.executors: list[ProcessPoolExecutor] = []
        self._finalizer: weakref.finalize | None = None

    def _start_workers(self, arguments: list[tuple[Any, ...]]) -> None:
        context = multiprocessing.get_context(self.start_method)
        self.executors = [
            ProcessPoolExecutor(
                max_workers=1, mp_context=context, initializer=_initialise_process, initargs=(os.getpid(),)
            )
            for _ in arguments
        ]
        self._finalizer = weakref.finalize(self, _shutdown_executors, list(self.executors))
        try:
            futures = [executor.submit(_process_start, *entry) for executor, entry in zip(self.executors, arguments)]
            for future in futures:
                future.result()
        except BaseException:
            self._stop_workers()
            raise

    def _invoke(self, method: str, arguments: list[tuple[Any, ...]]) -> list[Any]:
        futures = [
            executor.submit(_process_invoke, method, *entry) for executor, entry in zip(self.executors, arguments)
        ]
        return [future.result() for future in futures]

    def _stop_workers(self) -> None:
        futures = []
        for executor in self.executors:
            with contextlib.suppress(RuntimeError):  # an executor that broke cannot take the call
                futures.append(executor.submit(_process_stop))
        for future in futures:
            with contextlib.suppress(Exception):
                future.result()
        if self._finalizer is not None:
            self._finalizer()
        self.executors = []


# --------------------------------------------------------------------------------------------
# Ray.
# --------------------------------------------------------------------------------------------


class _RayWorker(SubtaskWorker):
    """A :class:`SubtaskWorker` that runs single-threaded in its Ray actor process."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        _initialise_process()
        super().__init__(*args, **kwargs)


class RayBackend(Backend):
    """One Ray actor (``num_cpus=1``) per worker.

    Args:
        n_workers: the number of actors.
        address: the Ray cluster to connect to (``"auto"``, ``"ray://host:10001"``...); ``None``
            uses an already initialised Ray, else ``ray.init()``'s default (``RAY_ADDRESS`` or a
            new local instance).
    """

    name = "ray"

    def __init__(self, n_workers: int, address: str | None = None) -> None:
        super().__init__(n_workers)
        try:
            import ray  # noqa: F401
        except ImportError as error:
            raise ImportError(
                "backend='ray' needs Ray: pip install 'robust-options[ray]' (or pip install 'ray[default]')"
            ) from error
        self.address = address
        self.actors: list[Any] = []

    @staticmethod
    def cluster_cpus(address: str | None = None) -> int:
        """The CPUs of the Ray cluster (connecting to it, or starting a local one, if Ray is not initialised)."""
        import ray

        if not ray.is_initialized():
            ray.init(address=address, ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
        return int(ray.cluster_resources().get("CPU", 0))

    def _start_workers(self, arguments: list[tuple[Any, ...]]) -> None:
        import ray

        cpus = self.cluster_cpus(self.address)
        if cpus < len(arguments):
            warnings.warn(
                f"n_workers: {len(arguments)} Ray actors need one CPU each but the cluster has {cpus}; "
                "the others wait until CPUs are added",
                stacklevel=3,
            )
        remote_worker = ray.remote(num_cpus=1)(_RayWorker)
        self.actors = [remote_worker.remote(*entry) for entry in arguments]
        ray.get([actor.subtasks.remote() for actor in self.actors])

    def _call(self, arguments: list[tuple[Any, ...]]) -> list[dict[int, TrainResult]]:
        import ray

        value_ref = ray.put(arguments[0][2])  # the same frozen value for every actor: store it once
        refs = [
            actor.train_iteration.remote(steps, seeds, value_ref, news, learning_rate, ent_coef)
            for actor, (steps, seeds, _, news, learning_rate, ent_coef) in zip(self.actors, arguments)
        ]
        return ray.get(refs)

    def _invoke(self, method: str, arguments: list[tuple[Any, ...]]) -> list[Any]:
        import ray

        return ray.get([getattr(actor, method).remote(*entry) for actor, entry in zip(self.actors, arguments)])

    def _stop_workers(self) -> None:
        import ray

        for actor in self.actors:
            with contextlib.suppress(Exception):
                ray.get(actor.close.remote())
            ray.kill(actor)
        self.actors = []


def make_backend(name: str, n_workers: int, *, ray_address: str | None = None) -> Backend:
    """The backend called ``name`` (``"process"``, ``"ray"`` or ``"sequential"``) with ``n_workers`` workers."""
    if name == "process":
        return ProcessBackend(n_workers)
    if name == "ray":
        return RayBackend(n_workers, address=ray_address)
    if name == "sequential":
        return SequentialBackend(n_workers)
    raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
