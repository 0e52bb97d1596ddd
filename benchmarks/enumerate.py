"""Throughput of enumeration and uniform sampling of input-trees.

Prints trees per second for ``enumerate_all`` (InputTree objects), ``enumerate_blocks`` (raw label
blocks) and ``sample_uniform`` on (6,4), (8,4) and (10,4), each measurement stopped after a time box,
with ratios against a baseline in the same run:

- ``enumerate_blocks`` against ``enumerate_all``;
- ``sample_uniform`` (batched) against a per-tree reference sampler made of the appendix-C building
  blocks (``random_partition``, ``random_shape``, ``random_labels``), the pre-vectorised code path.

Then it times a full enumeration of (8,4) through ``enumerate_blocks`` and projects the time that
``enumerate_all`` would take from its measured rate.

Run: ``python benchmarks/enumerate.py [--seconds 2] [--sizes 6,4 8,4 10,4]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from decomp_gym.combinatorics import (
    build_tree,
    count,
    count_by_groups,
    count_terms,
    enumerate_all,
    enumerate_blocks,
    leaf_groups,
    random_labels,
    random_partition,
    random_shape,
    sample_uniform,
)


def rate_enumerate_all(n: int, m: int, seconds: float) -> float:
    start = time.perf_counter()
    done = 0
    for _ in enumerate_all(n, m):
        done += 1
        if done % 1000 == 0 and time.perf_counter() - start > seconds:
            break
    return done / (time.perf_counter() - start)


def rate_blocks(n: int, m: int, seconds: float) -> tuple[float, bool]:
    start = time.perf_counter()
    done = 0
    finished = True
    for block in enumerate_blocks(n, m):
        done += len(block.labels)
        if time.perf_counter() - start > seconds:
            finished = False
            break
    return done / (time.perf_counter() - start), finished


def rate_sampler(n: int, m: int, seconds: float, batch: int = 1000) -> float:
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    done = 0
    while time.perf_counter() - start < seconds:
        done += len(sample_uniform(n, m, batch, rng))
    return done / (time.perf_counter() - start)


def reference_sample(n: int, m: int, rng: np.random.Generator) -> object:
    """One uniform tree, drawn one step at a time (appendix C, unvectorised)."""
    terms, by_r = count_terms(n, m), count_by_groups(n, m)
    rs = [r for r in sorted(by_r) if by_r[r]]
    r = rs[int(rng.choice(len(rs), p=np.array([by_r[r] / sum(by_r.values()) for r in rs])))]
    groups = random_partition(m, r, rng)
    ks = [k for k in range(1, r + 1) if terms[(r, k)]]
    k = ks[
        int(rng.choice(len(ks), p=np.array([terms[(r, k)] for k in ks], dtype=float) / sum(terms[(r, k)] for k in ks)))
    ]
    parents = random_shape(r, k, rng)
    return build_tree(n, m, groups, parents, random_labels(n, r, leaf_groups(parents), rng))


def rate_reference_sampler(n: int, m: int, seconds: float) -> float:
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    done = 0
    while time.perf_counter() - start < seconds:
        for _ in range(100):
            reference_sample(n, m, rng)
        done += 100
    return done / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="time box per measurement (default 2 s)")
    parser.add_argument("--sizes", nargs="+", default=["6,4", "8,4", "10,4"], help="n,m pairs (default 6,4 8,4 10,4)")
    args = parser.parse_args()
    sizes = [tuple(int(v) for v in s.split(",")) for s in args.sizes]
    box = args.seconds

    print(f"time box per measurement: {box:g} s; rates in trees per second")
    header = f"{'(n,m)':>8} {'N(n,m)':>13} {'enumerate_all':>14} {'enumerate_blocks':>17} {'blocks/all':>11} {'sample_uniform':>15} {'reference':>10} {'sample/ref':>11}"
    print(header)
    print("-" * len(header))
    measured = {}
    for n, m in sizes:
        all_rate = rate_enumerate_all(n, m, box)
        block_rate, _ = rate_blocks(n, m, box)
        sample_rate = rate_sampler(n, m, box)
        ref_rate = rate_reference_sampler(n, m, box)
        measured[(n, m)] = all_rate
        print(
            f"{f'({n},{m})':>8} {count(n, m):>13,} {all_rate:>14,.0f} {block_rate:>17,.0f} {block_rate / all_rate:>10.0f}x "
            f"{sample_rate:>15,.0f} {ref_rate:>10,.0f} {sample_rate / ref_rate:>10.1f}x"
        )

    n, m = 8, 4
    start = time.perf_counter()
    total = sum(len(block.labels) for block in enumerate_blocks(n, m))
    elapsed = time.perf_counter() - start
    assert total == count(n, m), (total, count(n, m))
    all_rate = measured.get((n, m)) or rate_enumerate_all(n, m, box)
    print()
    print(f"full enumeration of (8,4), {total:,} trees:")
    print(f"  enumerate_blocks            {elapsed:8.2f} s  (measured)")
    print(f"  enumerate_all (InputTree)   {total / all_rate:8.0f} s  (projected from {all_rate:,.0f} trees/s)")


if __name__ == "__main__":
    main()
