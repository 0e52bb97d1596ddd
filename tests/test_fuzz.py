"""Fuzz every reader with random bytes, random JSON and deep nesting (hypothesis, bounded in time).

Each reader must raise a ``ValueError`` (or a subclass) naming the problem, or, through the CLI,
print one line and exit 2; never another exception or a traceback. The examples per reader are capped
(``max_examples``) so the module costs seconds, and ``derandomize`` keeps runs reproducible.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_cli_common import COMMANDS, DIR_COMMANDS  # the commands that write a file, and those that write a folder

from decomp_gym import cli
from decomp_gym._validate import OptionError
from decomp_gym.agents.result import SearchResult
from decomp_gym.cli.common import MESSAGE_LIMIT
from decomp_gym.io import NotARegularFileError, write_json_atomic
from decomp_gym.synthesis import DecomposedPolicy
from decomp_gym.systems import SYSTEMS, UnregisteredSystemError, get_system, register_system, registered_system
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
    assert len(err) == 1 and "entry 0 of 'trees' has estimate" in err[0] and "a finite number" in err[0], err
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


# =====================================================================================================
# Round two (issue 25): files that name modules, module:attribute edge cases, deep JSON and other
# encodings in every reader, giant inputs, and output paths that are not regular files.
# =====================================================================================================

#: The one error line at most: MESSAGE_LIMIT characters of message after the "decomp-gym: error: " prefix.
BOUND = MESSAGE_LIMIT + len("decomp-gym: error: ")
TREE = "[pi_{F}(x, dx), pi_{tau}(theta, dtheta)]"
MARKER = "decomp_gym_fuzz_marker"


def _cli(capsys, *args) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _one_line(code: int, err: str) -> str:
    """The CLI's refusal: exit 2 and one bounded line, no traceback; returns the line."""
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("decomp-gym: error: "), err[-600:]
    assert len(lines[0]) <= BOUND, len(lines[0])
    return lines[0]


@pytest.fixture
def pythonpath(tmp_path, monkeypatch):
    """A folder on ``sys.path`` (as PYTHONPATH puts it), also the working folder, holding the marker module:
    importing ``decomp_gym_fuzz_marker`` writes the file ``IMPORTED`` (the fixture's value) and defines
    ``x``, the cart-pole."""
    folder = tmp_path / "pythonpath"
    folder.mkdir()
    flag = tmp_path / "IMPORTED"
    (folder / f"{MARKER}.py").write_text(
        f"import pathlib\npathlib.Path({str(flag)!r}).write_text('imported')\n"
        "from decomp_gym.systems import get_system\nx = get_system('cartpole')\n"
    )
    (folder / "refs_mod.py").write_text(
        "from decomp_gym.systems import get_system\n"
        "def needs(arg):\n    return get_system('cartpole')\n"
        "def builds_a_number():\n    return 42\n"
        "toy = get_system('cartpole')\n"
        "value = 3\n"
    )
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.chdir(folder)
    for name in (MARKER, "refs_mod", "this"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    yield flag
    for name in (MARKER, "refs_mod"):
        sys.modules.pop(name, None)


def _policy_file(path, entries: dict[str, bytes], header: dict | None = None, **changes) -> Path:
    """A copy of the fixture's policy with the header ``header`` (by default its own), fields replaced by ``changes``."""
    header = json.loads(str(np.load(io.BytesIO(entries["header.npy"])))) if header is None else header
    entries = {**entries, "header.npy": _npy(np.array(json.dumps({**header, **changes})))}
    with zipfile.ZipFile(path, "w") as archive:
        for name, blob in entries.items():
            archive.writestr(name, blob)
    return Path(path)


# ---- data files that name modules: nothing is imported ------------------------------------------------


def _named(result_files, policy_entries, tmp_path, reader: str, name: str):
    """Write a file of ``reader``'s kind whose system is ``name``; returns a callable that reads it (through the
    CLI: ``(code, err)``; through the API: the exception's message)."""
    if reader in ("merge", "exhaustive --resume"):
        path = tmp_path / "part.json"
        path.write_text(json.dumps({**result_files["exhaustive"], "system": name}))
        if reader == "merge":
            return ["merge", path, "--out", tmp_path / "merged.json"]
        return ["exhaustive", "cartpole", "--top", "3", "--out", path, "--resume", "--workers", "1", "--quiet"]
    if reader == "pick --front":
        path = tmp_path / "filtered.json"
        path.write_text(json.dumps({**result_files["filter"], "system": name}))
        return ["pick", "cartpole", "--front", path, "--max-params", "100000"]
    if reader == "SearchResult.load":
        old = {k: v for k, v in result_files["search"].items() if k not in ("state_names", "input_names")}
        path = tmp_path / "search.json"
        path.write_text(json.dumps({**old, "system": name}))
        return lambda: SearchResult.load(path)
    policy = _policy_file(tmp_path / "p.npz", policy_entries, system=name)
    if reader == "DecomposedPolicy.load":
        return lambda: DecomposedPolicy.load(policy)
    return ["rollout", "cartpole", "--policy", policy, "--analytic", "--seconds", "0.05"]


NAMING_READERS = [
    "merge",
    "exhaustive --resume",
    "pick --front",
    "SearchResult.load",
    "DecomposedPolicy.load",
    "rollout",
]


@pytest.mark.parametrize("name", [f"{MARKER}:x", "this:s"])
@pytest.mark.parametrize("reader", NAMING_READERS)
def test_a_file_naming_a_module_imports_nothing(
    pythonpath, tmp_path, capsys, result_files, policy_entries, reader, name
):
    _count("files naming modules")
    read = _named(result_files, policy_entries, tmp_path, reader, name)
    if callable(read):
        with pytest.raises(ValueError, match="not registered") as info:
            read()
        message = str(info.value)
        assert "never a module to import" in message and "pass" in message, message
    else:
        code, out, err = _cli(capsys, *read)
        if code != 0:
            message = _one_line(code, err)
        assert "Zen of Python" not in out + err
    assert not pythonpath.exists(), f"{reader} imported {name}"
    assert MARKER not in sys.modules and "this" not in sys.modules
    if reader == "merge":
        assert "--system" in message and "not registered" in message, message


def test_the_marker_module_is_imported_when_a_person_names_it(pythonpath, tmp_path, capsys, result_files):
    """The control of the test above: a typed module:attribute (an argument, --system) is imported."""
    path = tmp_path / "part.json"
    path.write_text(json.dumps({**result_files["exhaustive"], "system": f"{MARKER}:x"}))
    code, _, err = _cli(capsys, "merge", path, "--out", tmp_path / "m.json", "--system", "cartpole")
    assert code == 0, err  # the part is the cart-pole's: given on the command line, it merges
    assert not pythonpath.exists()
    code, _, err = _cli(capsys, "merge", path, "--out", tmp_path / "m.json", "--system", f"{MARKER}:x")
    assert code == 0 and pythonpath.read_text() == "imported", err  # its x is the cart-pole


def test_merge_in_a_fresh_process_does_not_run_a_module_from_the_working_folder(tmp_path, result_files):
    """The issue's report as it was run: a console process in the folder that holds the module."""
    folder = tmp_path / "work"
    folder.mkdir()
    (folder / f"{MARKER}.py").write_text("import pathlib\npathlib.Path('IMPORTED').write_text('imported')\n")
    (folder / "part.json").write_text(json.dumps({**result_files["exhaustive"], "system": f"{MARKER}:x"}))
    env = {**os.environ, "PYTHONPATH": str(folder)}
    proc = subprocess.run(
        [sys.executable, "-m", "decomp_gym.cli", "merge", "part.json", "--out", "m.json"],
        cwd=folder,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2 and not (folder / "IMPORTED").exists(), proc.stderr
    _one_line(proc.returncode, proc.stderr)


def test_registered_system_never_imports_and_says_what_to_pass(pythonpath):
    with pytest.raises(UnregisteredSystemError, match=r"the file names the system .* pass it yourself"):
        registered_system(f"{MARKER}:x", "the file", "pass it yourself")
    with pytest.raises(UnregisteredSystemError, match=r"\(100,000 characters\)"):
        registered_system("y" * 100_000)
    for bad in (None, 3, ["cartpole"], {"a": 1}):
        with pytest.raises(UnregisteredSystemError):
            registered_system(bad)
    assert not pythonpath.exists()
    assert registered_system("cartpole").name == "cartpole" and registered_system("manipulator", n_links=2).n == 4


# ---- module:attribute typed by a person: one line naming the value and the rule ------------------------

REFERENCES = {
    "..:x": "relative module",
    ".refs_mod:toy": "relative module",
    "json:dumps": "needs the argument(s) ['obj']",
    "refs_mod:needs": "needs the argument(s) ['arg']",
    "refs_mod:builds_a_number": "must build a ControlProblem, got int",
    "refs_mod:value": "must be a ControlProblem or a factory returning one, got int",
    "builtins:map": "cannot be inspected",
    "refs_mod:": "both dotted Python names",
    ":toy": "both dotted Python names",
    "refs mod:toy": "both dotted Python names",
    "refs_mod:a..b": "both dotted Python names",
    "os.path:join": "needs the argument(s)",
    "no_such_module_here:x": "cannot import module",
}


@pytest.mark.parametrize("reference", sorted(REFERENCES))
def test_module_attribute_edge_cases_are_one_line(pythonpath, capsys, reference):
    _count("module:attribute edge cases")
    with pytest.raises(ValueError) as info:
        get_system(reference)
    assert REFERENCES[reference] in str(info.value) and type(info.value) in (ValueError, OptionError)
    line = _one_line(*_cli(capsys, "estimate", reference, TREE)[::2])
    assert REFERENCES[reference] in line and repr(reference) in line, line


def test_merge_with_a_factory_that_needs_an_argument_is_one_line(pythonpath, tmp_path, capsys, result_files):
    path = tmp_path / "part.json"
    path.write_text(json.dumps({**result_files["exhaustive"], "system": "refs_mod:needs"}))
    line = _one_line(*_cli(capsys, "merge", path, "--out", tmp_path / "m.json")[::2])
    assert "not registered" in line and "--system" in line
    line = _one_line(*_cli(capsys, "merge", path, "--out", tmp_path / "m.json", "--system", "refs_mod:needs")[::2])
    assert "needs the argument(s) ['arg']" in line


def test_a_registered_factory_that_needs_an_argument_is_a_value_error(tmp_path):
    before = dict(SYSTEMS)
    try:
        register_system("needy", lambda arg: get_system("cartpole"))
        for resolve in (get_system, registered_system):
            with pytest.raises(ValueError, match=r"needs the argument\(s\) \['arg'\]"):
                resolve("needy")
        assert get_system("needy", arg=1).name == "cartpole"
    finally:
        SYSTEMS.clear()
        SYSTEMS.update(before)


# ---- checkpoints and shards with groups, parents or labels out of range ----------------------------------


def _first_candidate(data):
    block = next(b for b in data["blocks"].values() if b[3])
    return block, block[3][0]


CHECKPOINT_DAMAGE = {
    "group out of range": lambda d: _first_candidate(d)[1].__setitem__(4, [[0], [7]]),
    "groups of another block": lambda d: _first_candidate(d)[1].__setitem__(4, [[1], [0]]),
    "parent out of range": lambda d: _first_candidate(d)[1].__setitem__(5, [5, -1]),
    "label out of range": lambda d: _first_candidate(d)[1].__setitem__(6, [0, 9, 0, 1]),
    "negative label": lambda d: _first_candidate(d)[1].__setitem__(6, [0, -1, 0, 1]),
    "labels too short": lambda d: _first_candidate(d)[1].__setitem__(6, [0, 1]),
    "a leaf owns no state": lambda d: _first_candidate(d)[1].__setitem__(6, [0, 0, 0, 0]),
    "label a float": lambda d: _first_candidate(d)[1].__setitem__(6, [0, 1.5, 0, 1]),
    "fitness a string": lambda d: _first_candidate(d)[1].__setitem__(0, "0.1"),
    "fitness NaN": lambda d: _first_candidate(d)[1].__setitem__(0, "nan"),
    "f_comp negative": lambda d: _first_candidate(d)[1].__setitem__(2, -1.0),
    "candidate too short": lambda d: _first_candidate(d)[0][3].__setitem__(0, [0.1, 0.1]),
    "scored above trees": lambda d: _first_candidate(d)[0].__setitem__(1, 10**6),
    "unstable negative": lambda d: _first_candidate(d)[0].__setitem__(2, -1),
    "block number out of range": lambda d: d["blocks"].__setitem__("999", d["blocks"].pop("0")),
    "block number with a leading zero": lambda d: d["blocks"].__setitem__("00", d["blocks"].pop("0")),
    "block number not a number": lambda d: d["blocks"].__setitem__("x", d["blocks"].pop("0")),
    "more top trees than top_k": lambda d: _first_candidate(d)[0][3].extend(_first_candidate(d)[0][3] * 3),
}


@pytest.mark.parametrize("reader", ["exhaustive --resume", "merge"])
@pytest.mark.parametrize("damage", sorted(CHECKPOINT_DAMAGE))
def test_a_checkpoint_out_of_range_is_one_line_and_kept(tmp_path, capsys, result_files, damage, reader):
    _count("checkpoints out of range")
    data = json.loads(json.dumps(result_files["exhaustive"]))
    CHECKPOINT_DAMAGE[damage](data)
    path = tmp_path / "ckpt.json"
    path.write_text(json.dumps(data))
    before = path.read_bytes()
    if reader == "merge":
        args = ["merge", path, "--out", tmp_path / "merged.json"]
    else:
        args = ["exhaustive", "cartpole", "--top", "3", "--out", path, "--resume", "--workers", "1", "--quiet"]
    line = _one_line(*_cli(capsys, *args)[::2])
    assert "damaged exhaustive result file" in line and str(path) in line, line
    _a_rule_not_a_key(line)
    assert path.read_bytes() == before and not (tmp_path / "merged.json").exists()


def test_an_undamaged_checkpoint_still_resumes_and_merges(tmp_path, capsys, result_files):
    path = tmp_path / "ckpt.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(result_files["exhaustive"]).encode())  # a UTF-8 BOM stays accepted
    code, out, err = _cli(capsys, "merge", path, "--out", tmp_path / "m.json", "--json")
    assert code == 0, err
    assert json.loads(out)["top"] == result_files["exhaustive"]["top"]


# ---- every reader: deep JSON, other encodings, giant files, NaN, a FIFO --------------------------------


def _valid(result_files, reader: str) -> bytes:
    """A valid file for ``reader`` (its content classes are variations of it)."""
    if reader in ("merge", "exhaustive --resume", "exhaustive_search.load"):
        data = result_files["exhaustive"]
    elif reader == "pick --front":
        data = result_files["filter"]
    elif reader == "SearchResult.load":
        data = result_files["search"]
    elif reader == "load_optima":
        data = {"cartpole": 0.5}
    elif reader == "ppo env_options":
        data = {"settings": {"action": "factored", "observation": "table"}}
    else:  # tree files and JSON lines of trees
        return (TREE + "\n").encode()
    return json.dumps(data).encode()


def _reader(reader: str, path: Path, tmp_path: Path):
    """The reader ``reader`` of ``path``: CLI arguments, or a callable of the API."""
    from decomp_gym import exhaustive_search as ex
    from decomp_gym.agents.experiment import load_optima
    from decomp_gym.agents.ppo import env_options

    return {
        "merge": ["merge", path, "--out", tmp_path / "merged.json"],
        "exhaustive --resume": ["exhaustive", "cartpole", "--out", path, "--resume", "--top", "3", "--quiet"],
        "pick --front": ["pick", "cartpole", "--front", path, "--max-params", "1000000000"],
        "filter --from": ["filter", "cartpole", "--from", path, "--starts", "1", "--seconds", "0.1"],
        "estimate --batch": ["estimate", "cartpole", "--batch", path],
        "estimate TREE file": ["estimate", "cartpole", path],
        "solve TREE file": ["solve", "cartpole", path, "--num-points", "3", "--quiet", "--out", tmp_path / "p.npz"],
        "solve-batch TREES": ["solve-batch", "cartpole", path, "--out", tmp_path / "policies", "--num-points", "3"],
        "SearchResult.load": lambda: SearchResult.load(path),
        "exhaustive_search.load": lambda: ex.load(path, CARTPOLE),
        "load_optima": lambda: load_optima(path, ["cartpole"]),
        "ppo env_options": lambda: env_options(path),
    }[reader]


TEXT_READERS = [
    "merge",
    "exhaustive --resume",
    "pick --front",
    "filter --from",
    "estimate --batch",
    "estimate TREE file",
    "solve TREE file",
    "solve-batch TREES",
    "SearchResult.load",
    "exhaustive_search.load",
    "load_optima",
    "ppo env_options",
]

#: How each content class is made from a valid file's bytes, and what its message must say.
CONTENTS = {
    "deep lists": (lambda valid: b"[" * 100_000 + b"]" * 100_000, "deep"),
    "deep objects": (lambda valid: b'{"a": ' * 100_000 + b"1" + b"}" * 100_000, "deep"),
    "UTF-16": (lambda valid: valid.decode().encode("utf-16"), "UTF-8"),
    "UTF-32": (lambda valid: valid.decode().encode("utf-32"), "UTF-8"),
    "Latin-1": (lambda valid: valid[:-1] + " é\n".encode("latin-1"), "UTF-8"),
    "binary": (lambda valid: np.random.default_rng(25).bytes(4096), "UTF-8"),
    "NaN": (lambda valid: b'{"nan": NaN, ' + valid[1:] if valid.startswith(b"{") else b"[NaN]", "NaN"),
    "giant": (lambda valid: b'{"system": "' + b"x" * 1_500_000 + b'", "cartpole": "' + b"y" * 1_500_000 + b'"}', ""),
}


def _refusal(capsys, read) -> str:
    """The message of a reader's refusal: the CLI's one line, or the API's ValueError."""
    if callable(read):
        with pytest.raises(ValueError) as info:
            read()
        message = str(info.value)
        assert len(message) <= MESSAGE_LIMIT and "\n" not in message, len(message)
        return message
    return _one_line(*_cli(capsys, *read)[::2])


@pytest.mark.parametrize("content", sorted(CONTENTS))
@pytest.mark.parametrize("reader", TEXT_READERS)
def test_every_reader_refuses_bad_content_in_one_bounded_line(tmp_path, capsys, result_files, reader, content):
    _count(f"readers x {content}")
    make, expected = CONTENTS[content]
    valid = _valid(result_files, reader)
    if content == "NaN" and not valid.startswith(b"{"):
        expected = ""  # a tree line "[NaN]" is refused as a tree
    path = tmp_path / ("ppo_result.json" if reader == "ppo env_options" else "input.json")
    path.write_bytes(make(valid))
    before = path.read_bytes()
    message = _refusal(capsys, _reader(reader, tmp_path if reader == "ppo env_options" else path, tmp_path))
    assert expected in message, message
    if expected == "UTF-8":  # the encoding rule, naming the file
        assert str(path) in message and "not UTF-8 text" in message, message
    assert path.read_bytes() == before  # a reader never rewrites what it refused (exhaustive --resume's checkpoint)


@pytest.mark.parametrize("reader", [r for r in TEXT_READERS if not r.startswith(("solve", "filter"))])
def test_every_reader_takes_a_utf8_bom(tmp_path, capsys, result_files, reader):
    path = tmp_path / ("ppo_result.json" if reader == "ppo env_options" else "input.json")
    path.write_bytes(b"\xef\xbb\xbf" + _valid(result_files, reader))
    read = _reader(reader, tmp_path if reader == "ppo env_options" else path, tmp_path)
    if callable(read):
        read()
    else:
        code, _, err = _cli(capsys, *read)
        assert code == 0, err


@pytest.mark.parametrize("reader", TEXT_READERS)
def test_every_reader_refuses_a_fifo_without_blocking(tmp_path, capsys, reader):
    fifo = tmp_path / ("ppo_result.json" if reader == "ppo env_options" else "input.json")
    os.mkfifo(fifo)
    # a reader that opened the FIFO would block until a writer comes: this one comes after 10 s, so that the
    # test fails (on the assertions below) instead of hanging
    watchdog = threading.Timer(10.0, lambda: os.close(os.open(fifo, os.O_WRONLY)))
    watchdog.daemon = True
    watchdog.start()
    try:
        message = _refusal(capsys, _reader(reader, tmp_path if reader == "ppo env_options" else fifo, tmp_path))
    finally:
        watchdog.cancel()
    assert "FIFO" in message and str(fifo) in message, message
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_a_policy_that_is_a_fifo_or_has_a_deep_header_is_refused(tmp_path, capsys, policy_entries):
    fifo = tmp_path / "p.npz"
    os.mkfifo(fifo)
    watchdog = threading.Timer(10.0, lambda: os.close(os.open(fifo, os.O_WRONLY)))
    watchdog.daemon = True
    watchdog.start()
    try:
        with pytest.raises(ValueError, match="FIFO"):
            DecomposedPolicy.load(fifo, CARTPOLE)
        line = _one_line(*_cli(capsys, "rollout", "cartpole", "--policy", fifo, "--analytic")[::2])
    finally:
        watchdog.cancel()
    assert "FIFO" in line
    for deep in ("[" * 100_000 + "]" * 100_000, '{"a": ' * 100_000 + "1" + "}" * 100_000):
        deep_file = tmp_path / "deep.npz"
        with zipfile.ZipFile(deep_file, "w") as archive:
            for name, blob in {**policy_entries, "header.npy": _npy(np.array(deep))}.items():
                archive.writestr(name, blob)
        with pytest.raises(ValueError, match="not JSON"):
            DecomposedPolicy.load(deep_file, CARTPOLE)


@pytest.fixture(scope="module")
def policy_header(policy_entries) -> dict:
    return json.loads(str(np.load(io.BytesIO(policy_entries["header.npy"]))))


def test_policy_header_fields_are_checked(tmp_path, policy_entries, policy_header):
    """Every field of a policy header dropped or retyped: loaded (a field that is not read), or refused naming
    the field and the rule; never a bare key or a Python exception's name (a hand-edited or flipped header)."""
    _count("policy header fields")
    refused = 0
    for path, how in _variants(policy_header):
        if path[0] in ("format", "version"):
            continue
        file = tmp_path / "v.npz"
        _policy_file(file, policy_entries, _mutated(policy_header, path, how))
        try:
            DecomposedPolicy.load(file, CARTPOLE)
        except ValueError as exc:
            refused += 1
            _a_rule_not_a_key(str(exc))
            assert "malformed" not in str(exc) and "could not convert" not in str(exc), exc
    assert refused > 100
    bad = {**policy_header, "nodes": [{**policy_header["nodes"][0], "iterations": -3}] + policy_header["nodes"][1:]}
    with pytest.raises(ValueError, match="'iterations' must be a non-negative integer"):
        DecomposedPolicy.load(_policy_file(tmp_path / "n.npz", policy_entries, bad), CARTPOLE)


def test_pick_refuses_a_hand_edited_nan_or_infinite_estimate(tmp_path, capsys, result_files):
    damaged = json.loads(json.dumps(result_files["filter"]))
    for text, rule in (("NaN", "NaN"), ("1e999", "finite")):
        damaged["trees"][0]["estimate"] = "@"
        (tmp_path / "f.json").write_text(json.dumps(damaged).replace('"@"', text))
        line = _one_line(
            *_cli(capsys, "pick", "cartpole", "--front", tmp_path / "f.json", "--max-params", "100000")[::2]
        )
        assert rule in line and "f.json" in line, line


# ---- giant inputs: bounded messages that state the length -----------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ["estimate", "s" * 100_000, TREE],
        ["estimate", "cartpole", "[pi_{F}(x, dx), pi_{tau}(theta, " + "q" * 100_000 + ")]"],
        ["estimate", "cartpole", "pi_{" + "F" * 100_000],
        ["estimate", "cartpole", "z" * 100_000],
        ["filter", "cartpole", "--from", "f" * 100_000],
        ["search", "cartpole", "--evals", "2", "--out", "o" * 100_000],
        ["filter", "cartpole", "--from", "x.json", "--estimate", "e" * 100_000],
        ["solve", "cartpole", TREE, "--out", "d" * 5000 + "/p.npz"],
    ],
    ids=["system", "tree state", "tree notation", "tree or file", "--from", "--out", "a choice", "long folder"],
)
def test_giant_arguments_give_one_bounded_line(tmp_path, monkeypatch, capsys, args):
    _count("giant inputs")
    monkeypatch.chdir(tmp_path)
    line = _one_line(*_cli(capsys, *args)[::2])
    assert len(line) < 1200 and "characters" in line, line


def test_a_multi_megabyte_tree_file_gives_one_bounded_line(tmp_path, capsys):
    path = tmp_path / "tree.json"
    states = ", ".join(['"theta"'] * 1_000_000)
    path.write_text(f'[{{"inputs": ["F"], "states": ["x", "dx"]}}, {{"inputs": ["tau"], "states": [{states}]}}]')
    assert path.stat().st_size > 5_000_000
    for args in (["estimate", "cartpole", path], ["estimate", "cartpole", "--batch", path]):
        line = _one_line(*_cli(capsys, *args)[::2])
        assert len(line) < 1200 and str(path) in line and "repeated" in line, line
    with pytest.raises(ValueError) as info:
        get_system("x" * 100_000)
    assert len(str(info.value)) < 600 and "(100,000 characters)" in str(info.value)


# ---- outputs that are not regular files: never replaced ---------------------------------------------------

#: Every command that writes a file (``{bad}`` is the output path; test_cli_common's commands, plus the two that
#: read a file first) and every one that writes a folder.
WRITERS = {
    **COMMANDS,
    "merge": ("merge {part} --out {bad}", "--out"),
    "filter": ("filter cartpole --from {trees} --starts 1 --seconds 0.1 --out {bad}", "--out"),
}
DIR_WRITERS = {**DIR_COMMANDS, "solve-batch": ("solve-batch cartpole {trees} --num-points 3 --out {bad}", "--out")}


def _command(args: str, bad: Path, tmp_path: Path) -> list[str]:
    return [
        a.replace("{bad}", str(bad))
        .replace("{part}", str(tmp_path / "part.json"))
        .replace("{trees}", str(tmp_path / "trees.jsonl"))
        for a in args.split(" ")
    ]


def _specials(folder: Path) -> dict[str, Path]:
    """Paths that exist and are not regular files, made in ``folder``: a FIFO, links to a character device and
    to standard output, a socket, and (as root) a copy of a character device."""
    made = {"fifo": folder / "fifo", "link to /dev/null": folder / "null", "link to stdout": folder / "stdout"}
    os.mkfifo(made["fifo"])
    os.symlink("/dev/null", made["link to /dev/null"])
    os.symlink("/proc/self/fd/1" if Path("/proc/self/fd").is_dir() else "/dev/stdout", made["link to stdout"])
    sock = socket.socket(socket.AF_UNIX)
    try:
        sock.bind(str(folder / "sock"))
        made["socket"] = folder / "sock"
    except OSError:  # a folder path too long for a socket name
        pass
    finally:
        sock.close()
    try:
        os.mknod(folder / "chardev", 0o600 | stat.S_IFCHR, os.makedev(1, 3))
        made["character device"] = folder / "chardev"
    except (PermissionError, OSError):
        pass
    made["-"] = Path("-")
    return made


def _what_they_are(paths: dict[str, Path]) -> dict[str, tuple]:
    return {
        name: (os.lstat(p).st_mode, os.readlink(p) if p.is_symlink() else None)
        for name, p in paths.items()
        if name != "-"
    }


@pytest.fixture
def specials(tmp_path, monkeypatch, result_files):
    folder = Path(tempfile.mkdtemp(prefix="dg-"))  # short: a socket's path is limited to about 100 characters
    monkeypatch.chdir(tmp_path)
    (tmp_path / "part.json").write_text(json.dumps(result_files["exhaustive"]))
    (tmp_path / "trees.jsonl").write_text(TREE + "\n")
    try:
        made = _specials(folder)
        before = _what_they_are(made)
        yield made
        assert _what_they_are(made) == before  # nothing was replaced
        assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
        assert not (tmp_path / "-").exists()
    finally:
        shutil.rmtree(folder)


@pytest.mark.parametrize("command", sorted(WRITERS))
def test_no_command_replaces_an_output_that_is_not_a_regular_file(tmp_path, capsys, specials, command):
    _count("non-regular outputs")
    args, flag = WRITERS[command]
    for special in specials.values():
        line = _one_line(*_cli(capsys, *_command(args, special, tmp_path))[::2])
        assert flag in line and str(special) in line, line
        assert "not a regular file" in line or "standard output" in line, line


@pytest.mark.parametrize("command", sorted(DIR_WRITERS))
def test_no_command_writes_a_folder_over_a_special_file(tmp_path, capsys, specials, command):
    for name in ("fifo", "link to /dev/null"):
        line = _one_line(*_cli(capsys, *_command(DIR_WRITERS[command][0], specials[name], tmp_path))[::2])
        assert "not a folder" in line and str(specials[name]) in line, line


def test_the_writer_refuses_special_files_and_writes_through_a_link_to_a_regular_file(tmp_path, specials):
    for name, special in specials.items():
        if name == "-":
            continue
        with pytest.raises(NotARegularFileError, match="not a regular file"):
            write_json_atomic(special, {"a": 1})
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    os.symlink(target, link)
    write_json_atomic(link, {"a": 1})
    assert link.is_symlink() and os.readlink(link) == str(target) and json.loads(target.read_text()) == {"a": 1}
    dangling = tmp_path / "dangling.json"
    os.symlink(tmp_path / "made" / "new.json", dangling)
    write_json_atomic(dangling, [2])
    assert dangling.is_symlink() and json.loads((tmp_path / "made" / "new.json").read_text()) == [2]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "dangling.json",
        "link.json",
        "made",
        "part.json",
        "real.json",
        "trees.jsonl",
    ]  # no temporary file left anywhere


def test_a_search_writes_through_a_link_and_keeps_it(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    target = tmp_path / "results" / "search.json"
    target.parent.mkdir()
    target.write_text("old")
    os.symlink(target, tmp_path / "latest.json")
    code, _, err = _cli(
        capsys, "search", "cartpole", "--method", "random", "--evals", "3", "--no-progress", "--out", "latest.json"
    )
    assert code == 0, err
    assert (tmp_path / "latest.json").is_symlink() and SearchResult.load(target).unique == 3


def test_an_output_that_turns_special_during_the_run_goes_to_the_fallback(tmp_path, monkeypatch):
    from decomp_gym.cli.common import CliError, output_path, save_or_fallback

    monkeypatch.chdir(tmp_path)
    out = output_path(str(tmp_path / "r.json"))  # a regular path when the run starts ...
    os.mkfifo(out)  # ... and a FIFO when it ends
    with pytest.raises(CliError, match="not a regular file.*saved in") as info:
        save_or_fallback(out, lambda path: write_json_atomic(path, {"F": 1.5}), "search result")
    fallback = Path(str(info.value).split("saved in ")[1].split("'")[1])
    assert json.loads(fallback.read_text()) == {"F": 1.5} and stat.S_ISFIFO(os.stat(out).st_mode)


def test_the_cli_bounds_messages_it_does_not_build_and_keeps_the_others_whole():
    from decomp_gym.cli.common import one_line

    hostile = "invalid choice: '" + "y" * 100_000 + "' (choose from 'closed-loop', 'ddp')"
    assert one_line(hostile).endswith("'... (100,000 characters) (choose from 'closed-loop', 'ddp')")
    ordinary = "system 'a' needs " + "an argument " * 60 + "as 'b' does\non two lines"
    assert one_line(ordinary) == ordinary.replace("\n", " ")
    assert len(one_line("z " * 10_000)) < MESSAGE_LIMIT + 40
