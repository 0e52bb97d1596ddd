"""Exhaustive search on Ray against the local process pool, on the same blocks in the same run.

Each system is searched by the local pool (``workers`` processes), then through Ray: a cold run
that starts (or joins) Ray and its worker processes and stops them after, and a warm one in a
session whose workers are already running (as on a long-lived cluster). The local run is repeated last, so load drift on a shared machine shows. The script checks
that every run gives the identical top trees and Pareto set, and prints Ray's time over the pool's.

    python benchmarks/cluster.py                                     # biped, all blocks, 2 workers
    python benchmarks/cluster.py --systems manipulator --shard 1/8   # a fixed eighth of the arm's blocks
    python benchmarks/cluster.py --address HOST:6379                 # an existing cluster instead of a local Ray
"""

from __future__ import annotations

import argparse
import time

from decomp_gym import exhaustive_search as ex
from decomp_gym.parallel import ray_session
from decomp_gym.systems import get_system
from decomp_gym.warmup import warm_up


def tables(result) -> tuple:
    def rows(items):
        return [(t.tree, t.estimate.fitness, t.estimate.f_err, t.estimate.f_comp) for t in items]

    return rows(result.top), rows(result.pareto), result.count


def timed(system, **kwargs):
    start = time.perf_counter()
    result = ex.exhaustive(system, top=10, **kwargs)
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--systems", nargs="+", default=["biped"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--shard", default=None, metavar="I/K", help="time only this fixed shard of the blocks")
    parser.add_argument(
        "--address", default=None, help="Ray cluster address (default: a local Ray with --workers CPUs)"
    )
    args = parser.parse_args()
    shard = None if args.shard is None else tuple(int(v) for v in args.shard.split("/"))
    print(
        f"workers={args.workers} shard={args.shard or 'all'} ray={'local, started here' if args.address is None else args.address}"
    )
    print(
        f"{'system':12s} {'trees':>10s} {'pool s':>8s} {'ray cold s':>10s} {'ray warm s':>10s} {'pool again s':>12s} {'cold/pool':>9s} {'warm/pool':>9s} identical"
    )
    for name in args.systems:
        system = get_system(name)
        warm_up([system])  # compiled kernels loaded before any timing
        pool, base = timed(system, workers=args.workers, shard=shard)
        ray_kw = dict(backend="ray", address=args.address, workers=args.workers, shard=shard)
        cold, cold_result = timed(system, **ray_kw)  # starts (or joins) Ray and its workers, stops after
        with ray_session(args.address, args.workers):
            timed(system, **ray_kw)  # starts the session's worker processes
            warm, warm_result = timed(system, **ray_kw)
        again, again_result = timed(system, workers=args.workers, shard=shard)
        same = all(tables(r) == tables(base) for r in (cold_result, warm_result, again_result))
        ref = min(pool, again)
        print(
            f"{name:12s} {base.count:>10,} {pool:8.1f} {cold:10.1f} {warm:10.1f} {again:12.1f} {cold / ref:9.3f} {warm / ref:9.3f} {same}"
        )


if __name__ == "__main__":
    main()
