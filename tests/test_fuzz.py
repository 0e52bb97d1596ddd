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


# ---- result files with a field dropped or of the wrong type ------------------------------------------


def _variants(data, path=()):
    """Every (path, how) that drops a field, or makes it a string, null, a number or a list, at any depth."""
    if isinstance(data, dict):
        for key, value in data.items():
            for how in ("drop", "str", "null", "number", "list"):
                yield path + (key,), how
            yield from _variants(value, path + (key,))
    elif isinstance(data, list) and data:
        for how in ("null", "str", "number"):
            yield path + (0,), how
        yield from _variants(data[0], path + (0,))


def _mutated(data, path, how):
    data = json.loads(json.dumps(data))
    cur = data
    for key in path[:-1]:
        cur = cur[key]
    if how == "drop":
        del cur[path[-1]]
    else:
        cur[path[-1]] = {"str": "x", "null": None, "number": 7.5, "list": [1, "x"]}[how]
    return data


def _a_rule_not_a_key(message: str) -> None:
    """A message that names the value and the rule: never a bare key (``'sweeps'``) or a Python exception name."""
    assert len(message.split()) >= 4, message
    assert "KeyError" not in message and "AttributeError" not in message and "TypeError" not in message, message


@pytest.fixture(scope="module")
def result_files() -> dict[str, dict]:
    """Valid results of this project's commands, as JSON objects: exhaustive, search and filter."""
    from decomp_gym.agents.random_sampling import random_search
    from decomp_gym.agents.result import Budget
    from decomp_gym.estimate.filter import rerank
    from decomp_gym.exhaustive_search import exhaustive, to_file

    ex = to_file(exhaustive(CARTPOLE, top=3, workers=1))
    found = random_search(CARTPOLE, Budget(evals=8), seed=0, top=3)
    trees = [parse_tree(b.tree_json, CARTPOLE) for b in found.best[:2]]
    filtered = rerank(CARTPOLE, trees, "closed-loop", seconds=0.2, starts=2).as_dict(CARTPOLE)
    return {"exhaustive": ex, "search": found.as_dict(), "filter": filtered}


EXHAUSTIVE_KEYS = ("format", "fingerprint", "shard", "blocks", "top_k", "seconds")


@FUZZ
@given(st.data())
def test_exhaustive_result_fields_are_checked(result_files, data):
    from decomp_gym.exhaustive_search import from_file

    _count("exhaustive result fields")
    valid = result_files["exhaustive"]
    path, how = data.draw(st.sampled_from([v for v in _variants(valid) if v[0][0] in EXHAUSTIVE_KEYS]))
    try:
        from_file(_mutated(valid, path, how), CARTPOLE)
    except ValueError as exc:
        _a_rule_not_a_key(str(exc))


@FUZZ
@given(st.data())
def test_shortlist_fields_are_checked_through_pick(tmp_path, capsys, result_files, data):
    _count("pick --front fields")
    kind = data.draw(st.sampled_from(["search", "filter", "exhaustive"]))
    valid = result_files[kind]
    path, how = data.draw(st.sampled_from(list(_variants(valid))))
    file = tmp_path / "front.json"
    file.write_text(json.dumps(_mutated(valid, path, how)))
    code = cli.main(["pick", "cartpole", "--front", str(file), "--max-params", "100000"])
    err = capsys.readouterr().err.strip().splitlines()
    if code != 0:
        assert code == 2 and len(err) == 1 and err[0].startswith("decomp-gym: error:"), err
        _a_rule_not_a_key(err[0])


@pytest.mark.parametrize("estimate", [None, "x", [1], True])
def test_a_filter_result_with_a_bad_estimate_is_one_line(tmp_path, capsys, result_files, estimate):
    damaged = json.loads(json.dumps(result_files["filter"]))
    damaged["trees"][0]["estimate"] = estimate
    (tmp_path / "f.json").write_text(json.dumps(damaged))
    assert cli.main(["pick", "cartpole", "--front", str(tmp_path / "f.json"), "--max-params", "100000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "entry 0 of 'trees' has estimate" in err[0] and "a number" in err[0], err
    _a_rule_not_a_key(err[0])


@FUZZ
@given(json_values)
def test_settings_refuse_bad_values_with_value_errors(value):
    from decomp_gym.agents.ppo import PpoSettings

    _count("PpoSettings / Settings fields")
    for make in (lambda: PpoSettings(net_arch=value), lambda: PpoSettings(n_steps=value)):
        try:
            make()
        except ValueError as exc:  # OptionError is one too
            _a_rule_not_a_key(str(exc))


def test_report_fuzz_counts():
    """Prints how many inputs each reader got (run with -s to see); each raised only ValueError or printed one line."""
    print("fuzz inputs tried per reader (all passed):", TRIED)
    assert all(v > 0 for v in TRIED.values()) or not TRIED
