"""Make the package data of the certified optima (``decomp_gym/data/optima/SYSTEM.json``) from exhaustive result files.

Each input is the ``--out`` file of a complete exhaustive search. It is loaded and checked by
:func:`decomp_gym.exhaustive_search.load` (fingerprint of the system as registered now, every block
present), then written without its resume blocks, with each top tree's key (``tree.key().hex()``) and the
command that made it::

    decomp-gym exhaustive biped --top 10 --out biped_exhaustive.json
    decomp-gym exhaustive manipulator --top 10 --out manipulator_exhaustive.json --yes
    decomp-gym exhaustive quadcopter --top 10 --out quadcopter_exhaustive.json --yes
    python benchmarks/certified_optima.py biped_exhaustive.json manipulator_exhaustive.json quadcopter_exhaustive.json

(the system's name is read from each file). ``tests/test_optima.py`` rescores every shipped tree with a fresh
Evaluator.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from decomp_gym.exhaustive_search import load
from decomp_gym.io import write_text_atomic
from decomp_gym.systems import get_system
from decomp_gym.tree import InputTree

DATA = Path(__file__).resolve().parents[1] / "decomp_gym" / "data" / "optima"
COMMAND = "decomp-gym exhaustive {name} --top {top} --out {name}_exhaustive.json --yes"


def shipped(path: Path) -> tuple[str, dict]:
    """The system's name and the object to ship for one exhaustive result file."""
    data = json.loads(path.read_text())
    name = data.get("system")
    system = get_system(name)
    result = load(path, system)  # checks the format, the fingerprint and the blocks
    if not result.complete:
        raise SystemExit(f"{path}: the search is not complete ({result.count:,} of {result.total:,} trees)")
    out = {key: value for key, value in data.items() if key != "blocks"}
    for item in out["top"] + out["pareto"]:
        item["key"] = InputTree.from_json(item["tree_json"], system).key().hex()
    out["command"] = COMMAND.format(name=name, top=result.top_k)
    out["made_by"] = "python benchmarks/certified_optima.py FILE (the search's --out file, without its resume blocks)"
    return name, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", type=Path, help="exhaustive result files (--out of decomp-gym exhaustive)")
    parser.add_argument("--into", type=Path, default=DATA, help=f"folder to write into (default {DATA})")
    args = parser.parse_args()
    args.into.mkdir(parents=True, exist_ok=True)
    for path in args.files:
        name, out = shipped(path)
        target = args.into / f"{name}.json"
        write_text_atomic(target, json.dumps(out, indent=1) + "\n")
        best = out["top"][0]
        print(f"{name}: F_opt = {best['fitness']:.6e} ({best['tree']}), {out['count']:,} trees -> {target}")


if __name__ == "__main__":
    main()
