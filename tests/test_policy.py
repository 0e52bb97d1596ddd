"""Tests of decomp_gym.synthesis.policy's file reading: every node solved exactly once, finite tables, and
damaged or hostile files refused with a ValueError before numpy allocates what they claim."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from decomp_gym.synthesis import DecomposedPolicy, solve
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

TREE = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    system = get_system("cartpole")
    path = tmp_path_factory.mktemp("policy") / "cp.npz"
    solve(system, parse_tree(TREE, system), num_points=5, max_iter=2, num_action_samples=2).save(path)
    return system, path


def _entries(path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _write(path, entries: dict[str, bytes]):
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, blob in entries.items():
            archive.writestr(name, blob)
    return path


def _npy(array) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def _header(path) -> dict:
    return json.loads(str(np.load(io.BytesIO(_entries(path)["header.npy"]))))


def test_round_trip(saved):
    system, path = saved
    policy = DecomposedPolicy.load(path, system)
    assert policy.complete and np.all(np.isfinite(policy(np.zeros((3, system.n)))))


def test_a_duplicated_node_entry_is_refused(saved, tmp_path):
    system, path = saved
    entries = _entries(path)
    header = _header(path)
    header["nodes"] = [header["nodes"][0], header["nodes"][0]]  # node 0 twice, node 1 never
    entries["header.npy"] = _npy(np.array(json.dumps(header)))
    entries["policy_1.npy"], entries["value_1.npy"] = entries["policy_0.npy"], entries["value_0.npy"]
    with pytest.raises(ValueError, match="two solutions"):
        DecomposedPolicy.load(_write(tmp_path / "dup.npz", entries), system)


def test_complete_means_every_node_exactly_once(saved):
    system, path = saved
    policy = DecomposedPolicy.load(path, system)
    with pytest.raises(ValueError, match="two solutions"):
        DecomposedPolicy(system, policy.tree, policy.settings, (policy.solutions[0], policy.solutions[0]))
    partial = DecomposedPolicy(system, policy.tree, policy.settings, policy.solutions[:1])
    assert not partial.complete and partial.missing_nodes()


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_table_with_nan_or_inf_is_refused(saved, tmp_path, bad):
    system, path = saved
    entries = _entries(path)
    table = np.load(io.BytesIO(entries["policy_0.npy"]))
    table[1, 0] = bad
    entries["policy_0.npy"] = _npy(table)
    with pytest.raises(ValueError, match="NaN or infinite"):
        DecomposedPolicy.load(_write(tmp_path / "nan.npz", entries), system)


def _lying_shape(entries):
    # An .npy header claiming 10^12 floats over a few bytes of data.
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
    return {**entries, "value_0.npy": buffer.getvalue() + bytes(200)}


def _bomb(entries):
    # 64 MiB of zeros: a small compressed entry that unpacks far beyond what the grid needs.
    return {**entries, "value_0.npy": _npy(np.zeros(8 << 20))}


CORRUPT = {
    "empty": lambda entries: b"",
    "truncated": lambda entries: "truncate",
    "not a zip": lambda entries: b"hello, world",
    "header a list": lambda entries: {**entries, "header.npy": _npy(np.array(json.dumps([1, 2])))},
    "header null": lambda entries: {**entries, "header.npy": _npy(np.array("null"))},
    "header a number array": lambda entries: {**entries, "header.npy": _npy(np.arange(3))},
    "header deep": lambda entries: {**entries, "header.npy": _npy(np.array("[" * 100000 + "]" * 100000))},
    "nodes a string": lambda entries: {
        **entries,
        "header.npy": _npy(np.array(json.dumps({**_header_of(entries), "nodes": "abc"}))),
    },
    "no tables": lambda entries: {"header.npy": entries["header.npy"]},
    "lying shape": _lying_shape,
    "zip bomb": _bomb,
    "wrong shape": lambda entries: {**entries, "value_0.npy": _npy(np.zeros(7))},
}


def _header_of(entries) -> dict:
    return json.loads(str(np.load(io.BytesIO(entries["header.npy"]))))


@pytest.mark.parametrize("case", sorted(CORRUPT))
def test_a_damaged_file_is_a_value_error(saved, tmp_path, case):
    system, path = saved
    made = CORRUPT[case](_entries(path))
    target = tmp_path / "bad.npz"
    if made == "truncate":
        target.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif isinstance(made, bytes):
        target.write_bytes(made)
    else:
        _write(target, made)
    with pytest.raises(ValueError):
        DecomposedPolicy.load(target, system)


@pytest.mark.parametrize("flip", ["transpose", "reverse", "flatten", "swap"])
def test_flipped_tables_are_refused_in_one_line_naming_them(saved, tmp_path, capsys, flip):
    """Issue 25: a policy whose table arrays were transposed or reshaped, or whose header lists its nodes in another
    order (so that two nodes of equal grids would take each other's tables), is refused on load."""
    from decomp_gym import cli

    system, path = saved
    entries = _entries(path)
    policy = np.load(io.BytesIO(entries["policy_0.npy"]))
    if flip == "transpose":
        entries["policy_0.npy"] = _npy(policy.T)
    elif flip == "reverse":
        entries["policy_0.npy"] = _npy(policy.reshape(policy.shape[::-1]))
    elif flip == "flatten":
        entries["value_1.npy"] = _npy(np.load(io.BytesIO(entries["value_1.npy"]))[:, None])
    else:
        header = _header(path)
        header["nodes"] = header["nodes"][::-1]
        entries["header.npy"] = _npy(np.array(json.dumps(header)))
    bad = _write(tmp_path / f"{flip}.npz", entries)
    message = {
        "transpose": r"policy_0 has shape \(1, 25\) .* shape \(25, 1\)",
        "reverse": r"policy_0 has shape \(1, 25\) .* shape \(25, 1\)",
        "flatten": r"value_1 has shape \(25, 1\) .* shape \(25,\)",
        "swap": r"nodes are listed as \['pi_\{tau\}\(theta, dtheta\)', 'pi_\{F\}\(x, dx\)'\], not in the tree's solve order",
    }[flip]
    with pytest.raises(ValueError, match=message):
        DecomposedPolicy.load(bad, system)
    code = cli.main(["rollout", "cartpole", "--policy", str(bad), "--analytic", "--seconds", "0.1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("decomp-gym: error: policy file"), err
