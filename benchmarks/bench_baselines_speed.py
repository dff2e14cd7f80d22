"""Training throughput of MADDPG and PAIRED on Rooms, with a digest of what they learnt.

One short ``learn`` of each on ``RoomsEnv()`` (the common settings; PAIRED with ``n_steps=256``,
MADDPG with ``learning_starts=1000`` so that updates are included), torch on one thread. Prints env
steps/s and an MD5 digest of the final weights and logs: run it on two versions of the code (e.g.
``git stash``) to check that a speed-up changed nothing (same digest) and by how much it sped up.

    python benchmarks/bench_baselines_speed.py                 # PAIRED 6144, MADDPG 6000 steps
    python benchmarks/bench_baselines_speed.py --paired-steps 3072 --maddpg-steps 4000

The machine may be shared: compare numbers from one session only.
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import time
from collections.abc import Iterable
from typing import Any


def digest(state_dicts: Iterable[dict[str, Any]], extra: Any) -> str:
    """MD5 of ``extra`` (pickled) and every tensor of ``state_dicts``, in key order."""
    h = hashlib.md5(pickle.dumps(extra))
    for state in state_dicts:
        for key, value in sorted(state.items()):
            h.update(key.encode())
            h.update(value.detach().numpy().tobytes())
    return h.hexdigest()


def main() -> None:
    """Train each for the given steps; print steps/s and the digest."""
    import torch

    torch.set_num_threads(1)
    from robust_options.algos.baselines.maddpg import MADDPG
    from robust_options.algos.baselines.paired import PAIRED
    from robust_options.envs.rooms import RoomsEnv

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--paired-steps", type=int, default=6144)
    parser.add_argument("--maddpg-steps", type=int, default=6000)
    args = parser.parse_args()

    started = time.perf_counter()
    paired = PAIRED(RoomsEnv(), seed=3, n_steps=256).learn(args.paired_steps)
    wall = time.perf_counter() - started
    networks = [paired.protagonist.network.state_dict(), paired.antagonist.network.state_dict()]
    print(f"PAIRED: {paired.num_timesteps / wall:.0f} env steps/s, digest {digest(networks, paired.iteration_log)}")

    started = time.perf_counter()
    maddpg = MADDPG(RoomsEnv(), seed=3, learning_starts=1000).learn(args.maddpg_steps)
    wall = time.perf_counter() - started
    networks = [m.state_dict() for m in (*maddpg.actors.values(), *maddpg.critics.values())]
    print(f"MADDPG: {maddpg.num_timesteps / wall:.0f} env steps/s, digest {digest(networks, maddpg.episode_returns)}")


if __name__ == "__main__":
    main()
