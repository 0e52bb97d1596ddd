"""Tests of counting, enumeration and uniform sampling (paper appendices A and C) against independent truth."""

from __future__ import annotations

import itertools
from collections import Counter

import numpy as np
import pytest
from scipy.stats import chisquare

from decomp_gym.combinatorics import (
    build_tree,
    count,
    count_by_groups,
    count_terms,
    enumerate_all,
    enumerate_blocks,
    leaf_groups,
    prufer_to_parents,
    random_labels,
    random_partition,
    random_shape,
    sample_uniform,
    set_partitions,
    tree_shapes,
)
from decomp_gym.tree import InputTree

SIZES = [(n, m) for m in (2, 3, 4) for n in range(1, 7)]
SPEC_COUNTS = {(2, 2): 8, (4, 2): 44, (4, 4): 19_388, (6, 4): 396_716, (8, 4): 7_147_628, (10, 4): 121_645_676}


def canonical(tree: InputTree) -> frozenset:
    """A tree as a set of (inputs, own states, parent's inputs) triples."""
    parent = {id(child): node for node in tree.nodes for child in node.children}
    return frozenset(
        (
            frozenset(node.inputs),
            frozenset(node.states),
            frozenset(parent[id(node)].inputs) if id(node) in parent else None,
        )
        for node in tree.nodes
    )


def brute_force(n: int, m: int) -> set[frozenset]:
    """Every decomposition by naive search: any grouping, any parent map over groups, any state labelling."""
    out = set()
    for input_labels in itertools.product(range(m), repeat=m):
        # one labelling per partition: each label at most one more than the largest before it
        if any(input_labels[j] > max(input_labels[:j], default=-1) + 1 for j in range(m)):
            continue
        r = len(set(input_labels))
        if r < 2:
            continue
        groups = [frozenset(j for j in range(m) if input_labels[j] == g) for g in range(r)]
        for parent in itertools.product(range(-1, r), repeat=r):
            acyclic = True
            for g in range(r):
                seen, v = set(), g
                while v != -1 and acyclic:
                    if v in seen:
                        acyclic = False
                    seen.add(v)
                    v = parent[v]
            if not acyclic:
                continue
            leaves = [g for g in range(r) if g not in parent]
            for state_labels in itertools.product(range(r), repeat=n):
                if all(leaf in state_labels for leaf in leaves):
                    out.add(
                        frozenset(
                            (
                                groups[g],
                                frozenset(i for i in range(n) if state_labels[i] == g),
                                groups[parent[g]] if parent[g] >= 0 else None,
                            )
                            for g in range(r)
                        )
                    )
    return out


def block_bits(block, n: int, m: int) -> np.ndarray:
    """The (C, S) bits (C then S, row-major) of every tree of a block, straight from the spec's definition, shape (B, m*m + m*n)."""
    group_of = np.empty(m, dtype=int)
    for g, members in enumerate(block.groups):
        group_of[list(members)] = g
    C = np.zeros((m, m), dtype=np.int64)
    for j in range(m):
        parent = block.parents[group_of[j]]
        for k in range(m):
            C[j, k] = k != j and (group_of[k] == group_of[j] or (parent >= 0 and group_of[k] == parent))
    S = (block.labels[:, None, :] == group_of[None, :, None]).astype(np.int64)  # S[b, j, i]: x_i is own to u_j's group
    return np.concatenate([np.broadcast_to(C.ravel(), (len(S), m * m)), S.reshape(len(S), -1)], axis=1)


def block_codes(n: int, m: int) -> tuple[np.ndarray, Counter]:
    """The (C, S) bits of every enumerated tree as integers, vectorised over each block, and trees per (r, k)."""
    weights = 1 << np.arange(m * m + m * n, dtype=np.int64)
    codes, per_rk = [], Counter()
    for block in enumerate_blocks(n, m, max_block=4096):
        bits = block_bits(block, n, m)
        codes.append(bits @ weights)
        per_rk[(len(block.groups), len(leaf_groups(block.parents)))] += len(bits)
    return np.concatenate(codes), per_rk


# ---- counts --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("n", "m"), sorted(SPEC_COUNTS))
def test_count_matches_spec(n, m):
    assert count(n, m) == SPEC_COUNTS[(n, m)]


@pytest.mark.parametrize(("n", "m"), SIZES)
def test_block_enumeration_matches_count_with_unique_keys(n, m):
    codes, per_rk = block_codes(n, m)
    assert len(codes) == count(n, m)
    assert len(np.unique(codes)) == len(codes)
    assert {rk: v for rk, v in count_terms(n, m).items() if v} == dict(per_rk)


@pytest.mark.parametrize(("n", "m"), [(n, m) for n, m in SIZES if count(n, m) <= 20_000])
def test_enumerate_all_matches_count_with_unique_tree_keys(n, m):
    trees = list(enumerate_all(n, m))
    assert len(trees) == count(n, m)
    assert len({t.key() for t in trees}) == count(n, m)
    assert all(t.is_decomposition for t in trees)


@pytest.mark.parametrize(("n", "m"), [(5, 4), (6, 4)])
def test_block_keys_agree_with_tree_keys_on_a_subset(n, m):
    """The vectorised codes above are the trees' own (C, S): check on a strided subset of the big spaces."""
    rng = np.random.default_rng(n * 10 + m)
    checked = 0
    for block in enumerate_blocks(n, m):
        bits = block_bits(block, n, m)
        for row in rng.choice(len(block.labels), size=min(2, len(block.labels)), replace=False):
            tree = build_tree(n, m, block.groups, block.parents, block.labels[row])
            C, S = tree.key_matrices()
            np.testing.assert_array_equal(np.concatenate([C.ravel(), S.ravel()]), bits[row])
            assert InputTree.from_key(tree.key()) == tree
            checked += 1
    assert checked >= 400


@pytest.mark.parametrize(("n", "m"), [(1, 2), (2, 2), (3, 2), (4, 2), (1, 3), (2, 3), (3, 3), (1, 4), (2, 4), (3, 4)])
def test_enumeration_equals_brute_force(n, m):
    expected = brute_force(n, m)
    got = [canonical(t) for t in enumerate_all(n, m)]
    assert len(expected) == count(n, m)
    assert len(got) == len(set(got)) == len(expected)
    assert set(got) == expected


def test_count_by_groups_sums_to_count():
    for n, m in SIZES:
        assert sum(count_by_groups(n, m).values()) == count(n, m)


def test_building_blocks():
    assert [len(list(set_partitions(5, r))) for r in range(1, 6)] == [1, 15, 25, 10, 1]
    for r in range(1, 6):
        shapes = tree_shapes(r)
        assert (
            len(shapes) == len(set(shapes)) == (r + 1) ** (r - 1)
        )  # Cayley: rooted trees on r labelled nodes under a root
    # code (3, 3) over 0..3 with root 3: 0, 1 and 2 all hang under the root
    assert prufer_to_parents((3, 3), 3) == (-1, -1, -1)
    assert prufer_to_parents((1, 3), 3) == (1, -1, -1)


def test_bad_sizes_are_rejected():
    with pytest.raises(ValueError, match="positive integers"):
        count(0, 2)
    with pytest.raises(ValueError, match="at least two inputs"):
        sample_uniform(3, 1, 1, np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        sample_uniform(3, 2, 1, 0)
    with pytest.raises(ValueError, match="non-negative"):
        sample_uniform(3, 2, -1, np.random.default_rng(0))


# ---- the sampler --------------------------------------------------------------------------------


def _biased(n: int, m: int, size: int, rng: np.random.Generator, bias: str) -> list[InputTree]:
    """Appendix C with one step done wrong: ``r`` uniform, ``k`` uniform, or the shape uniform over all shapes."""
    terms = count_terms(n, m)
    by_r = count_by_groups(n, m)
    rs = [r for r in sorted(by_r) if by_r[r]]
    out = []
    for _ in range(size):
        r = (
            int(rng.choice(rs))
            if bias == "uniform_r"
            else rs[int(rng.choice(len(rs), p=np.array([by_r[r] for r in rs]) / sum(by_r.values())))]
        )
        groups = random_partition(m, r, rng)
        if bias == "uniform_shape":
            parents = tree_shapes(r)[int(rng.integers(len(tree_shapes(r))))]
        else:
            ks = [k for k in range(1, r + 1) if terms[(r, k)]]
            weights = np.ones(len(ks)) if bias == "uniform_k" else np.array([terms[(r, k)] for k in ks], dtype=float)
            parents = random_shape(r, ks[int(rng.choice(len(ks), p=weights / weights.sum()))], rng)
        out.append(build_tree(n, m, groups, parents, random_labels(n, r, leaf_groups(parents), rng)))
    return out


def _chi_square_p(n: int, m: int, trees: list[InputTree]) -> float:
    space = {t: idx for idx, t in enumerate(enumerate_all(n, m))}
    observed = np.zeros(len(space))
    for t in trees:
        observed[space[t]] += 1  # a KeyError here would be a sample outside the space
    return float(chisquare(observed).pvalue)


def _draws(n: int, m: int, per_tree: int = 50) -> int:
    return max(2000, per_tree * count(n, m))


@pytest.mark.parametrize(("n", "m"), [(2, 2), (4, 2), (3, 3)])
def test_sampler_is_uniform(n, m):
    trees = sample_uniform(n, m, _draws(n, m), np.random.default_rng(2024))
    assert all(isinstance(t, InputTree) and t.is_decomposition for t in trees)
    assert _chi_square_p(n, m, trees) > 1e-3


@pytest.mark.parametrize(
    ("n", "m", "bias"),
    [
        (2, 2, "uniform_shape"),
        (3, 3, "uniform_shape"),
        (2, 2, "uniform_k"),
        (4, 2, "uniform_k"),
        (3, 3, "uniform_k"),
        (3, 3, "uniform_r"),
    ],
)
def test_chi_square_catches_a_biased_sampler(n, m, bias):
    rng = np.random.default_rng(2024)
    assert _chi_square_p(n, m, _biased(n, m, _draws(n, m, per_tree=12), rng, bias)) < 1e-3


@pytest.mark.parametrize(("n", "m"), [(3, 3), (4, 2)])
def test_reference_sampler_without_bias_passes(n, m):
    """The same slow reference as the biased samplers, with nothing done wrong, passes: the test detects bias, not the reference."""
    rng = np.random.default_rng(7)
    assert _chi_square_p(n, m, _biased(n, m, _draws(n, m, per_tree=12), rng, bias="none")) > 1e-3


def test_sampler_is_reproducible_and_covers_large_systems():
    a = sample_uniform(10, 4, 50, np.random.default_rng(5))
    b = sample_uniform(10, 4, 50, np.random.default_rng(5))
    assert a == b
    assert len(set(a)) > 45
    # r > 5 takes the Pruefer rejection path instead of the shape table
    big = sample_uniform(8, 7, 20, np.random.default_rng(1))
    assert {t.num_groups for t in big} <= set(range(2, 8)) and all(t.is_decomposition for t in big)
    assert sample_uniform(3, 2, 0, np.random.default_rng(0)) == []


def test_leaf_count_distribution_of_the_sampler_for_seven_groups():
    """For r = 7 (the Pruefer path), the number of leaves follows count_terms (chi-square)."""
    n, m = 7, 7
    terms = count_terms(n, m)
    trees = [t for t in sample_uniform(n, m, 1500, np.random.default_rng(3))]
    rk = Counter((t.num_groups, len(t.leaves)) for t in trees)
    keys = [key for key, v in terms.items() if v]
    total = sum(terms.values())
    expected = np.array([terms[key] / total * len(trees) for key in keys])
    observed = np.array([rk[key] for key in keys], dtype=float)
    big = expected >= 5  # pool the rare cells
    obs = np.append(observed[big], observed[~big].sum())
    exp = np.append(expected[big], expected[~big].sum())
    assert chisquare(obs, exp).pvalue > 1e-3
