"""Evaluation adversaries: who picks the subtasks when a set of options is judged.

* :class:`~robust_options.envs.core.RandomAdversary` (re-exported): uniform over the allowed next
  subtasks, per step, from the env's seeded generator.
* :class:`ExhaustiveAdversary`: every task of the given length that respects the env's
  ``successors``, each run for the same number of episodes; the worst task's success rate is the
  true worst case over sequences (up to sampling of start states). Refuses task spaces larger than
  ``max_tasks``.
* :class:`MCTSAdversary`: the paper's protocol (its reference code: ``mcts_adversary``). UCT over
  subtask sequences: the tree's nodes are task prefixes, the root's children the first subtask.
  Each simulation is one episode with the options; at every completion the next subtask is picked
  by UCB1 (``c = 1.414``) inside the tree and uniformly at random beyond it; the reward is 1 when
  the options fail within the task (crash or time out before all ``length`` subtasks are done),
  else 0; each simulation expands at most one node (a node's children become selectable
  once the node has been visited). After ``n_simulations = 1000`` simulations the adversary follows the
  child with the most failures from the root down (ties: more visits, then lower index); where the
  tree ends before ``length`` the task is completed uniformly at random (seeded), and that task is
  evaluated on fresh episodes.

The per-episode tree walk (:class:`MCTSTreeWalk`) and a searched :class:`MCTSAdversary` implement
the env's :class:`~robust_options.envs.core.Adversary` interface, so they can be installed with
``env.unwrapped.set_adversary``. ``n_parallel > 1`` runs that many simulations at once (tree
parallelism with a virtual loss: a simulation in flight counts as a visit without a failure, which
steers concurrent simulations apart); ``n_parallel = 1`` is the sequential UCT of the reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robust_options._validation import non_negative, positive_int
from robust_options.envs.core import Adversary, AdversaryContext, RandomAdversary
from robust_options.eval.rollouts import EnvPool, EpisodeOutcome, EpisodeRequest, run_episodes

__all__ = [
    "ExhaustiveAdversary",
    "MCTSAdversary",
    "MCTSNode",
    "MCTSSearchResult",
    "MCTSTreeWalk",
    "RandomAdversary",
    "count_tasks",
    "enumerate_tasks",
    "first_subtasks",
]

DEFAULT_MAX_TASKS = 10_000


def _check_length(length: Any) -> int:
    return int(positive_int(length, "length"))  # subtasks per task


def first_subtasks(num_subtasks: int, initial_subtask: int | None) -> np.ndarray:
    """The subtasks a task may start with: the env's fixed ``initial_subtask``, or any."""
    if initial_subtask is None:
        return np.arange(num_subtasks)
    return np.array([int(initial_subtask)])


def count_tasks(successors: np.ndarray, length: int, initial_subtask: int | None = None) -> int:
    """The number of tasks of ``length`` subtasks allowed by ``successors`` (exact, no enumeration)."""
    length = _check_length(length)
    allowed = np.asarray(successors, dtype=bool)
    # Python integers: counts grow like K^length and would overflow int64.
    counts = [0] * allowed.shape[0]
    for s in first_subtasks(allowed.shape[0], initial_subtask):
        counts[int(s)] = 1
    for _ in range(length - 1):
        counts = [sum(counts[i] for i in range(len(counts)) if allowed[i, j]) for j in range(len(counts))]
    return sum(counts)


def enumerate_tasks(successors: np.ndarray, length: int, initial_subtask: int | None = None) -> list[tuple[int, ...]]:
    """Every task of ``length`` subtasks allowed by ``successors``, in lexicographic order of indices."""
    length = _check_length(length)
    allowed = np.asarray(successors, dtype=bool)
    tasks: list[tuple[int, ...]] = [(int(s),) for s in first_subtasks(allowed.shape[0], initial_subtask)]
    for _ in range(length - 1):
        tasks = [(*task, int(nxt)) for task in tasks for nxt in np.flatnonzero(allowed[task[-1]])]
    return tasks


@dataclass
class ExhaustiveAdversary:
    """Every task of the given length, each run for the same episodes; the worst one is the adversary's pick.

    Args:
        max_tasks: refuse (``ValueError``) task spaces with more tasks than this.
    """

    max_tasks: int = DEFAULT_MAX_TASKS

    def __post_init__(self) -> None:
        positive_int(self.max_tasks, "max_tasks")

    def tasks(self, successors: np.ndarray, length: int, initial_subtask: int | None = None) -> list[tuple[int, ...]]:
        """The tasks to run; ``ValueError`` if there are more than ``max_tasks``."""
        n = count_tasks(successors, length, initial_subtask)
        if n > self.max_tasks:
            raise ValueError(
                f"exhaustive: {n} tasks of length {length} exceed max_tasks={self.max_tasks}; "
                "use the mcts adversary, a shorter length, or raise max_tasks"
            )
        return enumerate_tasks(successors, length, initial_subtask)


@dataclass(eq=False)
class MCTSNode:
    """A node of the MCTS tree: the task prefix ending with ``subtask``.

    Attributes:
        subtask: the last subtask of the prefix (``None`` at the root).
        depth: the prefix's length.
        visits: finished simulations through this node.
        failures: how many of them failed (the total reward).
        pending: simulations through this node still running (virtual loss).
        children: subtask -> child, created when the node is first expanded.
    """

    subtask: int | None
    depth: int
    visits: int = 0
    failures: float = 0.0
    pending: int = 0
    children: dict[int, MCTSNode] | None = None

    def expand(self, allowed: Sequence[int] | np.ndarray) -> dict[int, MCTSNode]:
        """Create the children for the ``allowed`` next subtasks (once) and return them."""
        if self.children is None:
            self.children = {int(s): MCTSNode(int(s), self.depth + 1) for s in allowed}
        return self.children

    def ucb(self, parent_visits: int, c: float) -> float:
        """UCB1 of this node as a child: mean failure + ``c * sqrt(ln(parent_visits) / visits)``.

        Simulations in flight count as visits without a failure (the virtual loss); a node with
        neither visits nor simulations in flight scores infinity, so every child is tried once.
        """
        n = self.visits + self.pending
        if n == 0:
            return math.inf
        return self.failures / n + c * math.sqrt(math.log(max(parent_visits, 1)) / n)

    def best_child(self) -> MCTSNode | None:
        """The visited child with the most failures (ties: more visits, then lower subtask index)."""
        if not self.children:
            return None
        visited = [c for c in self.children.values() if c.visits > 0]
        if not visited:
            return None
        return max(visited, key=lambda c: (c.failures, c.visits, -_subtask(c)))

    def size(self) -> int:
        """The number of nodes in the subtree rooted here."""
        return 1 + sum(c.size() for c in (self.children or {}).values())


def _subtask(child: MCTSNode) -> int:
    """The subtask of a non-root node (only the root has none)."""
    assert child.subtask is not None, "the MCTS root has no subtask"
    return child.subtask


def _select(node: MCTSNode, allowed: Sequence[int] | np.ndarray, c: float, rng: np.random.Generator) -> MCTSNode:
    """UCB1 among the children of ``node`` for the ``allowed`` subtasks; unvisited children first."""
    children = node.expand(allowed)
    candidates = [children[int(s)] for s in allowed if int(s) in children]
    if not candidates:
        raise ValueError(f"MCTS: no tree child for the allowed subtasks {list(allowed)}")
    parent_visits = node.visits + node.pending
    scores = [child.ucb(parent_visits, c) for child in candidates]
    best = max(scores)
    tied = [child for child, score in zip(candidates, scores) if score == best]
    return tied[int(rng.integers(len(tied)))] if len(tied) > 1 else tied[0]


class MCTSTreeWalk(Adversary):
    """One simulation's walk down the MCTS tree, as the env's adversary for that episode.

    Inside the tree it picks by UCB1 and marks the nodes it passes as pending; past the tree's edge
    it picks uniformly at random. :meth:`backpropagate` records the episode's reward on the path.
    """

    def __init__(self, root: MCTSNode, c: float, rng: np.random.Generator, first_allowed: Sequence[int]) -> None:
        self.c = float(c)
        self.rng = rng
        self.path: list[MCTSNode] = [root]
        self.in_tree = True
        root.pending += 1
        child = _select(root, first_allowed, self.c, rng)
        self.first_subtask = _subtask(child)
        self._enter(child)

    def _enter(self, child: MCTSNode) -> None:
        child.pending += 1
        self.path.append(child)

    def choose(self, context: AdversaryContext) -> int:
        """UCB1 inside the tree (expanding a visited node), uniform random past it."""
        allowed = np.flatnonzero(context.allowed)
        node = self.path[-1]
        if self.in_tree and node.visits > 0:
            child = _select(node, allowed, self.c, self.rng)
            self._enter(child)
            return _subtask(child)
        # The node was reached for the first time: this simulation stops growing the tree here.
        self.in_tree = False
        return int(allowed[self.rng.integers(len(allowed))])

    def backpropagate(self, reward: float) -> None:
        """Add this simulation's reward (1: the options failed) to every node on its path."""
        for node in self.path:
            node.pending -= 1
            node.visits += 1
            node.failures += reward


@dataclass
class MCTSSearchResult:
    """What an MCTS search found.

    Attributes:
        task: the adversary's task (the most-failing path, completed at random past the tree).
        tree_depth: how much of ``task`` came from the tree (the rest was completed at random).
        simulations: simulations run.
        failures: simulations in which the options failed.
        env_steps: env steps the search used.
        tree_size: nodes in the tree, root included.
    """

    task: tuple[int, ...]
    tree_depth: int
    simulations: int
    failures: int
    env_steps: int
    tree_size: int


@dataclass
class MCTSAdversary(Adversary):
    """UCT search over subtask sequences for the task on which the options fail most often.

    Args:
        n_simulations: the search budget, in simulations (one episode each; reference: 1000).
        c: the UCB1 exploration constant (reference: 1.414).
        n_parallel: simulations run at once (1: sequential UCT, as in the reference).
        seed: seeds the search's own choices (ties, random rollouts, the random completion);
            ``None``: take the seed that :func:`~robust_options.eval.evaluate` is given.

    After :meth:`search`, :attr:`root` holds the tree and :meth:`choose` follows it greedily (the
    child with the most failures; uniform random past the tree), so the searched adversary can be
    installed in an env like any other.
    """

    n_simulations: int = 1000
    c: float = 1.414
    n_parallel: int = 1
    seed: int | None = None
    root: MCTSNode | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("n_simulations", "n_parallel"):
            positive_int(getattr(self, name), name)
        non_negative(self.c, "c")

    def search(
        self,
        policy: Any,
        pool: EnvPool,
        length: int,
        *,
        seed: int | None = None,
        deterministic: bool = True,
        progress: Any = None,
    ) -> MCTSSearchResult:
        """Run the search with ``policy`` on the pool's env for tasks of ``length`` subtasks.

        ``seed`` is used where the adversary was built without one.
        """
        length = _check_length(length)
        base_seed = self.seed if self.seed is not None else seed
        search_seeds, choice_seeds, completion_seeds = np.random.SeedSequence(base_seed).spawn(3)
        rng = np.random.default_rng(choice_seeds)
        episode_seeds = np.random.default_rng(search_seeds).integers(0, 2**31 - 1, size=self.n_simulations)
        env = pool.multitask
        successors = np.asarray(env.successors, dtype=bool)
        first = [int(s) for s in first_subtasks(env.num_subtasks, env.initial_subtask)]
        root = MCTSNode(None, 0)
        root.expand(first)
        self.root = root
        failures = 0

        def requests() -> Iterator[EpisodeRequest]:
            for i in range(self.n_simulations):
                walk = MCTSTreeWalk(root, self.c, rng, first)
                options = {"initial_subtask": walk.first_subtask, "max_subtasks": length}
                yield EpisodeRequest(options=options, seed=int(episode_seeds[i]), adversary=walk, tag=walk)

        def record(request: EpisodeRequest, outcome: EpisodeOutcome) -> None:
            nonlocal failures
            failed = not outcome.success
            failures += int(failed)
            request.tag.backpropagate(1.0 if failed else 0.0)

        steps = run_episodes(
            policy,
            pool,
            requests(),
            batch_size=self.n_parallel,
            deterministic=deterministic,
            on_outcome=record,
            progress=progress,
        )
        task, depth = self._greedy_task(successors, length, np.random.default_rng(completion_seeds))
        return MCTSSearchResult(
            task=task,
            tree_depth=depth,
            simulations=self.n_simulations,
            failures=failures,
            env_steps=steps,
            tree_size=root.size(),
        )

    def _greedy_task(
        self, successors: np.ndarray, length: int, rng: np.random.Generator
    ) -> tuple[tuple[int, ...], int]:
        task: list[int] = []
        # search() built the tree and expanded its root before asking for the task.
        assert self.root is not None and self.root.children is not None
        node: MCTSNode | None = self.root
        while node is not None and len(task) < length:
            node = node.best_child()
            if node is not None:
                task.append(_subtask(node))
        depth = len(task)
        if not task:
            first = list(self.root.children)
            task.append(first[int(rng.integers(len(first)))])
        while len(task) < length:
            allowed = np.flatnonzero(successors[task[-1]])
            task.append(int(allowed[rng.integers(len(allowed))]))
        return tuple(task), depth

    def initial_subtask(self) -> int:
        """The first subtask of the searched task (the root's most-failing child)."""
        node = self._require_root().best_child()
        if node is None:
            raise RuntimeError("the MCTS tree has no visited first subtask; run search() with more simulations")
        return _subtask(node)

    def choose(self, context: AdversaryContext) -> int:
        """Follow the searched tree greedily along the episode's history; uniform random past it."""
        node: MCTSNode | None = self._require_root()
        for subtask in context.history:
            assert node is not None  # the loop breaks when it falls off the tree
            children = node.children or {}
            node = children.get(int(subtask))
            if node is None:
                break
        allowed = np.flatnonzero(context.allowed)
        if node is not None and node.children:
            visited = [c for s, c in node.children.items() if context.allowed[s] and c.visits > 0]
            if visited:
                return _subtask(max(visited, key=lambda c: (c.failures, c.visits, -_subtask(c))))
        return int(allowed[context.np_random.integers(len(allowed))])

    def _require_root(self) -> MCTSNode:
        if self.root is None:
            raise RuntimeError("MCTSAdversary.search() has not been run: there is no tree to follow")
        return self.root


# The adversaries evaluate() and the CLI know by name.
ADVERSARY_NAMES: dict[str, Callable[..., Any]] = {
    "random": RandomAdversary,
    "mcts": MCTSAdversary,
    "exhaustive": ExhaustiveAdversary,
}
