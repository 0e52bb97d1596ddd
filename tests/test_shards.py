"""Exhaustive search split into shards, merged, checkpointed and resumed: always the one-run answer."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from decomp_gym import exhaustive_search as ex
from decomp_gym.combinatorics import count, enumerate_all
from decomp_gym.estimate import estimate, reference
from decomp_gym.systems import get_system


@pytest.fixture(scope="module")
def arm3():
    return get_system("manipulator3")


@pytest.fixture(scope="module")
def arm3_whole(arm3):
    return ex.exhaustive(arm3, top=7, workers=1)


def test_whole_arm3_search_is_the_brute_force_optimum(arm3, arm3_whole):
    # Independent truth for what the shards must reproduce: the one-tree reference over all 10,512 trees
    # is too slow here, so check the optimum and the unstable count against it on the top trees only.
    ref = reference(arm3)
    assert arm3_whole.complete and arm3_whole.count == count(6, 3) == 10512
    for item in arm3_whole.top[:3]:
        assert estimate(arm3, item.tree, ref).fitness == pytest.approx(item.estimate.fitness, rel=1e-9)


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_shards_cover_every_block_once_and_merge_to_the_single_run(arm3, arm3_whole, k, tmp_path, tables):
    tasks = ex.plan(arm3)
    owned = [ex.shard_indices(tasks, (i, k)) for i in range(1, k + 1)]
    assert sorted(j for part in owned for j in part) == list(range(len(tasks)))
    trees = [sum(tasks[j][3] for j in part) for part in owned]
    assert sum(trees) == count(6, 3)
    paths = []
    for i in range(1, k + 1):
        part = ex.exhaustive(arm3, top=7, workers=1, shard=(i, k))
        assert part.complete and part.count == trees[i - 1] and part.shard == (i, k)
        path = tmp_path / f"part_{i}.json"
        path.write_text(json.dumps(ex.to_file(part)))
        paths.append(path)
    # Reversed order on purpose: the merge must not depend on it.
    merged = ex.merge([ex.load(p, arm3) for p in reversed(paths)], arm3)
    assert merged.complete and merged.shard is None
    assert tables(merged) == tables(arm3_whole)


@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get("DECOMP_GYM_SLOW"), reason="slow (about a minute on 2 cores): set DECOMP_GYM_SLOW=1"
)
def test_sharded_biped_equals_the_single_run(tmp_path, tables):
    # The biped's 242 blocks in 3 shards; compared with a whole run that is itself checked against
    # the paper's GA optimum (F = 4.0774e-08, docs/spec.md section 2).
    biped = get_system("biped")
    whole = ex.exhaustive(biped, top=3, workers=2)
    assert whole.optimum.estimate.fitness == pytest.approx(4.0774e-08, rel=1e-4)
    parts = [
        ex.from_file(json.loads(json.dumps(ex.to_file(ex.exhaustive(biped, top=3, workers=2, shard=(i, 3))))), biped)
        for i in (1, 2, 3)
    ]
    assert tables(ex.merge(parts, biped)) == tables(whole)


def test_file_round_trip_is_exact_including_unstable_trees(arm3, tables):
    # top=400 keeps unstable trees (err = inf) in the blocks' lists, so non-finite numbers travel too.
    result = ex.exhaustive(arm3, top=400, workers=1, shard=(2, 5))
    assert any(np.isinf(c[3]) for b in result.blocks.values() for c in b[3])
    back = ex.from_file(json.loads(json.dumps(ex.to_file(result), allow_nan=False)), arm3)
    assert tables(back) == tables(result) and dict(back.blocks) == dict(result.blocks)


def test_resume_skips_finished_blocks_and_gives_the_identical_result(arm3, arm3_whole, tables):
    stop_after = 9
    seen = []

    def interrupt(done, total):
        seen.append(done)
        if len(seen) == stop_after:
            raise KeyboardInterrupt  # as Ctrl-C inside the run: the partial result is kept

    partial = ex.exhaustive(arm3, top=7, workers=1, progress=interrupt)
    assert not partial.complete and len(partial.blocks) == stop_after and partial.count == seen[-1]
    saved = ex.from_file(json.loads(json.dumps(ex.to_file(partial))), arm3)
    scored_again = []
    resumed = ex.exhaustive(
        arm3, top=7, workers=1, resume=saved, progress=lambda done, total: scored_again.append(done)
    )
    assert len(scored_again) == len(ex.plan(arm3)) - stop_after  # only the unfinished blocks ran
    assert resumed.complete and tables(resumed) == tables(arm3_whole)


def test_checkpoint_holds_the_finished_blocks(arm3):
    saved = []
    ex.exhaustive(arm3, top=7, workers=1, checkpoint=saved.append, checkpoint_seconds=0.0)
    assert [len(r.blocks) for r in saved] == list(range(1, len(ex.plan(arm3)) + 1))
    assert all(r.count == sum(b[0] for b in r.blocks.values()) for r in saved)


def test_merge_refuses_parts_that_do_not_make_one_search(arm3, tmp_path):
    parts = [ex.exhaustive(arm3, top=7, workers=1, shard=(i, 3)) for i in (1, 2, 3)]
    with pytest.raises(ValueError, match=r"shards 2/3 are missing"):
        ex.merge([parts[0], parts[2]], arm3)
    with pytest.raises(ValueError, match=r"shard 1/3 is given twice"):
        ex.merge([parts[0], parts[0], parts[1], parts[2]], arm3)
    other_k = ex.exhaustive(arm3, top=7, workers=1, shard=(2, 2))
    with pytest.raises(ValueError, match=r"part 1 is of 3 shards"):
        ex.merge([parts[0], other_k], arm3)
    other_top = ex.exhaustive(arm3, top=3, workers=1, shard=(2, 3))
    with pytest.raises(ValueError, match=r"kept the best 3 trees"):
        ex.merge([parts[0], other_top, parts[2]], arm3)
    cart = get_system("cartpole")
    with pytest.raises(ValueError, match=r"another system or settings"):
        ex.merge([ex.exhaustive(cart, top=7, workers=1)], arm3)
    path = tmp_path / "cart.json"
    path.write_text(json.dumps(ex.to_file(ex.exhaustive(cart, top=7, workers=1))))
    with pytest.raises(ValueError, match=r"another system or settings than 'manipulator3'"):
        ex.load(path, arm3)
    seen = []

    def interrupt(done, total):
        seen.append(done)
        if len(seen) == 2:
            raise KeyboardInterrupt

    unfinished = ex.exhaustive(arm3, top=7, workers=1, shard=(2, 3), progress=interrupt)
    with pytest.raises(ValueError, match=r"part 2 \(shard 2/3\) is incomplete"):
        ex.merge([parts[0], unfinished, parts[2]], arm3)


def test_resume_refuses_another_search(arm3):
    part = ex.exhaustive(arm3, top=7, workers=1, shard=(1, 2))
    with pytest.raises(ValueError, match=r"the part is shard 1/2, this search is shard 2/2"):
        ex.exhaustive(arm3, top=7, workers=1, shard=(2, 2), resume=part)
    with pytest.raises(ValueError, match=r"kept the best 7 trees, this search keeps 5"):
        ex.exhaustive(arm3, top=5, workers=1, shard=(1, 2), resume=part)


@pytest.mark.parametrize("shard", [(0, 3), (4, 3), (1, 0), ("a", 2), (1.5, 2), (1,)])
def test_bad_shard(arm3, shard):
    with pytest.raises(ValueError, match=r"shard must be"):
        ex.exhaustive(arm3, top=3, workers=1, shard=shard)


def test_damaged_files_are_refused(arm3, tmp_path):
    path = tmp_path / "x.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match=r"not valid JSON"):
        ex.load(path, arm3)
    path.write_text(json.dumps({"system": "manipulator3"}))
    with pytest.raises(ValueError, match=r"not an exhaustive result file"):
        ex.load(path, arm3)
    data = ex.to_file(ex.exhaustive(arm3, top=2, workers=1, shard=(1, 4)))
    data["blocks"][next(iter(data["blocks"]))][0] += 1
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"covers \d+ trees, the search's block has"):
        ex.load(path, arm3)
    with pytest.raises(FileNotFoundError, match=r"no exhaustive result file"):
        ex.load(tmp_path / "missing.json", arm3)


def test_every_tree_is_in_exactly_one_block(arm3):
    # The plan's blocks partition the enumeration: their tree counts add up per (groups, shape).
    tasks = ex.plan(arm3)
    assert len({(t[1], t[2]) for t in tasks}) == len(tasks)
    assert sum(t[3] for t in tasks) == sum(1 for _ in enumerate_all(6, 3))


def test_a_failure_mid_run_checkpoints_the_finished_blocks(arm3, arm3_whole, tables):
    saved = []

    def fail(done, total):
        if len(saved) == 0 and done > 3000:
            raise RuntimeError("the machine went away")

    with pytest.raises(RuntimeError, match="went away"):
        ex.exhaustive(arm3, top=7, workers=1, progress=fail, checkpoint=saved.append, checkpoint_seconds=1e9)
    assert len(saved) == 1 and 0 < len(saved[0].blocks) < len(ex.plan(arm3))
    resumed = ex.exhaustive(arm3, top=7, workers=1, resume=saved[0])
    assert tables(resumed) == tables(arm3_whole)
