"""Cost of robust evaluation on the MuJoCo envs, which sets their evaluation budgets (``EnvInfo.evaluation_episodes``,
``EnvInfo.mcts_simulations`` in ``robust_options/envs/registry.py``).

For each env (``RobustAntRooms-v0``, ``RobustPickPlace-v0``) an untrained ROSAC with the registry's settings
(its networks are what a trained one runs) is evaluated on one torch thread, and the CPU seconds of this
process are measured (``time.process_time``: one core's work, whatever else the machine runs):

* an untrained episode against the random adversary, in a batch (it ends at the first subtask's time
  limit: an untrained policy completes nothing);
* an episode as long as a whole task can be (``evaluation_task_length`` x ``subtask_time_limit`` steps:
  one subtask with that time limit), in a batch and alone: what a trained policy's episodes cost at most;
* an MCTS simulation on tasks of the env's length, 16 at a time (``RunConfig``'s ``mcts_parallel``) and
  alone (the CLI's ``evaluate`` and a spec's default);
* one periodic evaluation (``RobustEvalCallback`` with the registry's budget, random and MCTS, 16
  simulations at a time), as the untrained policy runs it and with whole-task-length episodes.

Needs the mujoco extra (``pip install -e ".[mujoco]"``)::

    python benchmarks/bench_eval_budget.py
    python benchmarks/bench_eval_budget.py --quick   # a smoke run
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import write_report
from robust_options.algos.registry import get_algorithm
from robust_options.envs.core import get_multitask_env
from robust_options.envs.registry import get_env_info
from robust_options.eval import EnvPool, RobustEvalCallback, evaluate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

RESULTS = Path(__file__).resolve().parent / "results" / "eval_budget"
ENVS = ("RobustAntRooms-v0", "RobustPickPlace-v0")


def _cpu(function: Any, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    """``function(*args, **kwargs)`` and the CPU seconds it took."""
    started = time.process_time()
    value = function(*args, **kwargs)
    return value, time.process_time() - started


def measure(env_id: str, episodes: int, simulations: int) -> dict[str, Any]:
    """The figures of the module docstring for ``env_id``."""
    info = get_env_info(env_id)
    spec = get_algorithm("rosac")
    env = gym.make(env_id)
    model = spec.make(env, seed=0, verbose=0, **spec.hyperparameters(env_id, buffer_size=1000))
    limit = get_multitask_env(env).subtask_time_limit
    length = info.evaluation_task_length
    quick = dict(seed=0, progress_bar=False)
    out: dict[str, Any] = {
        "env": env_id,
        "length": length,
        "subtask_time_limit": limit,
        "policy_kwargs": spec.hyperparameters(env_id).get("policy_kwargs"),
    }

    pool = EnvPool.from_env(env_id)
    pool.ensure(max(episodes, 16))  # the copies are built once, as a training callback's are
    evaluate(model, pool, "random", length=length, n_episodes=1, **quick)  # torch's first calls
    result, cpu = _cpu(evaluate, model, pool, "random", length=length, n_episodes=episodes, **quick)
    out["untrained_episode"] = {"episodes": episodes, "steps": result.env_steps / episodes, "cpu_s": cpu / episodes}

    whole = EnvPool.from_env(env_id, env_kwargs={"subtask_time_limit": length * limit})
    whole.ensure(episodes)
    alone = max(2, episodes // 4)  # a whole task alone is the slowest measurement: fewer of them
    for name, n, batch in (("whole_task_episode_batched", episodes, episodes), ("whole_task_episode_alone", alone, 1)):
        result, cpu = _cpu(evaluate, model, whole, "random", length=1, n_episodes=n, batch_size=batch, **quick)
        out[name] = {"episodes": n, "batch": batch, "steps": result.env_steps / n, "cpu_s": cpu / n}

    for name, parallel in (("mcts_simulation_16_at_a_time", 16), ("mcts_simulation_alone", 1)):
        kwargs = {"n_simulations": simulations, "n_parallel": parallel}
        result, cpu = _cpu(evaluate, model, pool, "mcts", length=length, n_episodes=1, adversary_kwargs=kwargs, **quick)
        # The one episode on the found task is an untrained episode: its cost comes off.
        search = cpu - out["untrained_episode"]["cpu_s"]
        out[name] = {
            "simulations": simulations,
            "steps": result.search["env_steps"] / simulations,
            "cpu_s": search / simulations,
        }

    whole_tasks = {"length": 1, "env_kwargs": {"subtask_time_limit": length * limit}}
    for name, kwargs in (("periodic_evaluation", {}), ("periodic_evaluation_whole_tasks", whole_tasks)):
        callback = RobustEvalCallback(env_id, eval_freq=1, adversary_kwargs={"mcts": {"n_parallel": 16}}, **kwargs)
        callback.init_callback(model)
        callback.pool.ensure(max(callback.n_episodes, 16))
        row, cpu = _cpu(callback.evaluate_now)
        out[name] = {
            "episodes": callback.n_episodes,
            "simulations": callback.results[-1][1]["mcts"].search["simulations"],
            "random_env_steps": row["random_env_steps"],
            "mcts_env_steps": row["mcts_env_steps"],
            "cpu_s": cpu,
        }
    env.close()
    return out


def _markdown(report: dict[str, Any]) -> str:
    lines = [
        "# Evaluation cost on the MuJoCo envs (their evaluation budgets)",
        "",
        f"Command: `{report['command']}`. CPU seconds of one process, one torch thread "
        f"({report['machine']['cpu_model']}, {report['machine']['cpus']} CPUs shared with other jobs; "
        f"load average {report['load_average'][0]:.1f}); an untrained ROSAC with the registry's networks.",
        "",
        "| env | budget (episodes, simulations) | untrained episode | whole-task episode, batched / alone "
        "| MCTS simulation, 16 at a time / alone | one periodic evaluation: as run / whole tasks |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for env in report["envs"]:
        budget = env["periodic_evaluation"]
        lines.append(
            f"| `{env['env']}` | {budget['episodes']}, {budget['simulations']} "
            f"| {env['untrained_episode']['cpu_s']:.3f} s ({env['untrained_episode']['steps']:.0f} steps) "
            f"| {env['whole_task_episode_batched']['cpu_s']:.2f} s / {env['whole_task_episode_alone']['cpu_s']:.2f} s "
            f"({env['whole_task_episode_batched']['steps']:.0f} steps) "
            f"| {env['mcts_simulation_16_at_a_time']['cpu_s']:.3f} s / {env['mcts_simulation_alone']['cpu_s']:.3f} s "
            f"({env['mcts_simulation_16_at_a_time']['steps']:.0f} steps) "
            f"| {budget['cpu_s']:.1f} s / {env['periodic_evaluation_whole_tasks']['cpu_s']:.1f} s |"
        )
    lines += [
        "",
        "An untrained episode ends at its first subtask's time limit; a whole-task episode runs as long as a "
        "task of the env's length can (every subtask to its limit), the most a trained policy's episode costs. "
        "The budgets are chosen so that the last column stays near a minute.",
    ]
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark; write JSON and Markdown results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=16, help="episodes per measurement (16)")
    parser.add_argument("--simulations", type=int, default=32, help="MCTS simulations per measurement (32)")
    parser.add_argument("--quick", action="store_true", help="a smoke run: 2 episodes, 4 simulations")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if args.quick:
        args.episodes, args.simulations = 2, 4
    out = args.out or RESULTS / ("eval_budget_quick" if args.quick else "eval_budget")
    torch.set_num_threads(1)
    report = {
        "benchmark": "bench_eval_budget",
        "command": " ".join(["python benchmarks/bench_eval_budget.py", *sys.argv[1:]]),
        "machine": machine(),
        "load_average": os.getloadavg(),
        "envs": [measure(env_id, args.episodes, args.simulations) for env_id in ENVS],
    }
    markdown = _markdown(report)
    print(markdown)
    write_report(out, report, markdown)


if __name__ == "__main__":
    main()
