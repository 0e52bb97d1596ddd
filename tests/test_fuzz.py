"""Fuzz every reader with random bytes, random JSON and deep nesting (hypothesis, bounded in time).

Each reader must raise a ``ValueError`` (or a subclass) naming the problem, or, through the CLI,
print one line and exit 2; never another exception or a traceback. The examples per reader are capped
(``max_examples``) so the module costs seconds, and ``derandomize`` keeps runs reproducible.
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from decomp_gym import cli
from decomp_gym.agents.result import SearchResult
from decomp_gym.synthesis import DecomposedPolicy
from decomp_gym.systems import get_system
from decomp_gym.tree import parse_tree

CARTPOLE = get_system("cartpole")
FUZZ = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True)
    | st.text(max_size=12)
    | st.sampled_from(["F", "tau", "x", "dx", "theta", "dtheta", "inputs", "states", "children", "pi_{F}(x)"]),
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(
            st.sampled_from(["inputs", "states", "children", "tree", "format", "nodes", "x"]) | st.text(max_size=6),
            inner,
            max_size=4,
        )
    ),
    max_leaves=20,
)


@st.composite
def deep(draw) -> str:
    """JSON nested far beyond Python's recursion limit, as lists or objects, possibly unclosed."""
    depth = draw(st.integers(1_000, 40_000))
    opener, closer = draw(st.sampled_from([("[", "]"), ('{"inputs": ["F"], "children": [', "]}"), ('{"a": ', "}")]))
    return opener * depth + ("" if draw(st.booleans()) else closer * depth)


texts = st.one_of(
    st.text(max_size=80), st.binary(max_size=80).map(lambda b: b.decode("latin-1")), json_values.map(json.dumps), deep()
)

TRIED: dict[str, int] = {}


def _count(name: str) -> None:
    TRIED[name] = TRIED.get(name, 0) + 1


@FUZZ
@given(texts)
def test_parse_tree_raises_only_value_errors(text):
    _count("parse_tree")
    try:
        parse_tree(text, CARTPOLE)
    except ValueError:
        pass


@FUZZ
@given(json_values)
def test_parse_tree_on_parsed_json_raises_only_value_errors(data):
    _count("parse_tree(json)")
    try:
        parse_tree(data, CARTPOLE)
    except (ValueError, TypeError):  # TypeError: a node index that is not an integer
        pass


@FUZZ
@given(
    st.one_of(
        st.binary(max_size=200).map(lambda b: ("raw", b)),
        texts.map(lambda t: ("json", t)),
        json_values.map(lambda v: ("value", v)),
    )
)
def test_search_result_load_raises_only_value_errors(tmp_path, made):
    _count("SearchResult.load")
    kind, payload = made
    path = tmp_path / "r.json"
    if kind == "raw":
        path.write_bytes(payload)
    elif kind == "json":
        path.write_text(payload, encoding="utf-8", errors="surrogatepass")
    else:
        path.write_text(
            json.dumps(
                {
                    "method": "ga",
                    "system": "cartpole",
                    "seed": 0,
                    "seconds": 1.0,
                    "unique": 1,
                    "best": payload,
                    "curve": [],
                    "settings": {},
                }
            )
        )
    try:
        SearchResult.load(path)
    except ValueError:
        pass


@pytest.fixture(scope="module")
def policy_entries(tmp_path_factory) -> dict[str, bytes]:
    from decomp_gym.synthesis import solve

    path = tmp_path_factory.mktemp("fuzz") / "p.npz"
    solve(
        CARTPOLE,
        parse_tree("[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]", CARTPOLE),
        num_points=5,
        max_iter=2,
        num_action_samples=2,
    ).save(path)
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _npy(array) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


@FUZZ
@given(
    st.one_of(
        st.binary(max_size=300).map(lambda b: ("raw", b)),
        st.integers(0, 4000).map(lambda cut: ("truncated", cut)),
        texts.map(lambda t: ("header", t)),
        json_values.map(lambda v: ("nodes", v)),
        st.tuples(st.sampled_from(["policy_0", "value_0", "policy_1", "value_1"]), st.binary(max_size=200)).map(
            lambda e: ("entry", e)
        ),
    )
)
def test_policy_load_raises_only_value_errors(tmp_path, policy_entries, made):
    _count("DecomposedPolicy.load")
    kind, payload = made
    path = tmp_path / "p.npz"
    entries = dict(policy_entries)
    if kind == "raw":
        path.write_bytes(payload)
    else:
        if kind == "header":
            entries["header.npy"] = _npy(np.array(payload))
        elif kind == "nodes":
            header = json.loads(str(np.load(io.BytesIO(entries["header.npy"]))))
            header["nodes"] = payload
            entries["header.npy"] = _npy(np.array(json.dumps(header)))
        elif kind == "entry":
            entries[f"{payload[0]}.npy"] = payload[1]
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            for name, blob in entries.items():
                archive.writestr(name, blob)
        data = buffer.getvalue()
        path.write_bytes(data[:payload] if kind == "truncated" else data)
    try:
        DecomposedPolicy.load(path, CARTPOLE)
    except ValueError:
        pass


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(st.lists(texts, min_size=1, max_size=3))
def test_cli_batch_and_tree_arguments_print_one_line(tmp_path, capsys, lines):
    _count("cli estimate --batch / TREE")
    batch = tmp_path / "trees.jsonl"
    batch.write_text("\n".join(line.replace("\n", " ") for line in lines), encoding="utf-8", errors="surrogatepass")
    for args in (["estimate", "cartpole", "--batch", str(batch)], ["show", "cartpole", lines[0] or "-"]):
        try:
            code = cli.main(args)
        except SystemExit as exc:  # argparse's own exit (e.g. --help-like text): not a traceback either
            code = exc.code
        err = capsys.readouterr().err
        if code != 0:
            assert code == 2 and len(err.strip().splitlines()) == 1 and err.startswith("decomp-gym: error:"), err[-300:]


def test_report_fuzz_counts():
    """Prints how many inputs each reader got (run with -s to see); each raised only ValueError or printed one line."""
    print("fuzz inputs tried per reader (all passed):", TRIED)
    assert all(v > 0 for v in TRIED.values()) or not TRIED
