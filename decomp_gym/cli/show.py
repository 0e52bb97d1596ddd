"""The ``show`` sub-command of ``decomp-gym``: one decomposition in words, numbers and a picture.

``decomp-gym show SYSTEM TREE [--out tree.png] [--json]``
    TREE is a tree (JSON, a JSON file or the paper's notation) or a policy file (``.npz`` from ``solve`` or
    ``design``), whose tree is shown. Prints the tree in the paper's notation and in JSON, its sub-problems (per node, child-first: the
    inputs ``U_v``, own states ``X_v``, subtree states ``X^_v``, the DP grid size
    ``prod num_points[X^_v]`` and the action samples ``prod num_action_samples[U_v]``), the number of
    policy parameters (``sum_v |U_v| prod num_points[X^_v]``) and the LQR estimate (``err_lqr``,
    ``F_comp``, ``F``). ``--out`` draws the tree as a PNG: one box per node with its inputs and own
    states, edges to the parent, the virtual root on top.

User errors raise ``ValueError``/``FileNotFoundError`` (one line and exit status 2 through ``cli.main``).
"""

from __future__ import annotations

import argparse
import json
import math

from ..tree import InputTree

__all__ = ["add_show_parser", "cmd_show", "describe", "format_text", "subproblems"]


def add_show_parser(sub) -> argparse.ArgumentParser:
    """Add ``show`` to the sub-command action ``sub``; returns its parser."""
    p = sub.add_parser(
        "show",
        help="print a decomposition's notation, JSON, sub-problems and estimate; draw it as a PNG",
        description=(
            "decomp-gym show SYSTEM TREE [--out tree.png] [--json]\n"
            "TREE is a tree (JSON, a JSON file or the paper's notation) or a policy file (.npz from solve or\n"
            "design), whose tree is shown. Prints the tree in the paper's notation and in JSON, its sub-problems (per node, child-first: the\n"
            "inputs U_v, own states X_v, subtree states X^_v, the DP grid size\n"
            "prod num_points[X^_v] and the action samples prod num_action_samples[U_v]), the number of\n"
            "policy parameters (sum_v |U_v| prod num_points[X^_v]) and the LQR estimate (err_lqr,\n"
            "F_comp, F). --out draws the tree as a PNG: one box per node with its inputs and own\n"
            "states, edges to the parent, the virtual root on top."
        )
        + "\n\nexamples:\n"
        "  decomp-gym show biped '[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]' --out tree.png\n"
        "  decomp-gym show quadcopter tree.json --json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("system", help="registered system name (biped, manipulator, quadcopter, cartpole, ...)")
    p.add_argument("tree", help="JSON text, a JSON file, paper notation, or a policy file (.npz)")
    p.add_argument("--out", default=None, metavar="FILE.png", help="draw the tree into this PNG")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(handler=cmd_show)
    return p


# ---- figures ---------------------------------------------------------------------------------------


def subproblems(system, tree: InputTree) -> list[dict]:
    """The sub-problems of ``tree``, child-first (the order they are solved in).

    Returns
    -------
    list of dict
        Per node: ``inputs``, ``states`` (own), ``subtree_states`` (``X^_v``), ``children`` (their
        inputs), ``grid`` (``prod num_points[X^_v]``), ``action_samples``
        (``prod num_action_samples[U_v]``) and ``parameters`` (``|U_v| * grid``).
    """
    out = []
    for node in tree.solve_order:
        grid = math.prod(int(system.num_points[i]) for i in node.subtree_states)
        samples = math.prod(int(system.num_action_samples[j]) for j in node.inputs)
        out.append(
            {
                "inputs": [system.input_names[j] for j in node.inputs],
                "states": [system.state_names[i] for i in node.states],
                "subtree_states": [system.state_names[i] for i in node.subtree_states],
                "children": [[system.input_names[j] for j in c.inputs] for c in node.children],
                "grid": grid,
                "action_samples": samples,
                "parameters": len(node.inputs) * grid,
            }
        )
    return out


def describe(system, tree: InputTree) -> dict:
    """Everything ``show`` prints, as a JSON-ready object."""
    from ..estimate import estimate

    est = estimate(system, tree)
    return {
        "system": system.name,
        "tree": tree.notation(system),
        "tree_json": tree.to_json(system),
        "subproblems": subproblems(system, tree),
        "policy_parameters": tree.num_policy_parameters(system.num_points),
        "joint_policy_parameters": system.m * math.prod(int(k) for k in system.num_points),
        **est.as_dict(),
        "floor": est.floor,
    }


def format_text(info: dict) -> str:
    """The human-readable form of :func:`describe`'s object (an ``err_lqr`` within ``floor`` reads as an exact 0)."""
    from ..estimate.display import err_text

    lines = [
        f"{info['system']}: {info['tree']}",
        "",
        "JSON:",
        "  " + json.dumps(info["tree_json"]),
        "",
        "sub-problems (solved in this order):",
    ]
    header = f"  {'#':>2}  {'inputs':<16} {'own states':<24} {'subtree states X^_v':<34} {'grid':>12} {'samples':>9}"
    lines.append(header)
    for k, sp in enumerate(info["subproblems"], 1):
        lines.append(
            f"  {k:>2}  {', '.join(sp['inputs']):<16} {', '.join(sp['states']) or '-':<24} {', '.join(sp['subtree_states']):<34} {sp['grid']:>12,} {sp['action_samples']:>9,}"
        )
    lines.append("")
    lines.append(
        f"policy parameters: {info['policy_parameters']:,} (undecomposed: {info['joint_policy_parameters']:,})"
    )
    err = err_text(info["err_lqr"], info.get("floor"), 6, long=True)
    lines.append(f"LQR estimate: err_lqr = {err}   F_comp = {info['f_comp']:.6g}   F = {info['fitness']:.6g}")
    return "\n".join(lines)


# ---- handler ---------------------------------------------------------------------------------------


def _policy_tree(system, path: str) -> InputTree:
    """The tree of a policy file (its header's, read without loading the tables)."""
    from pathlib import Path

    from ..synthesis import DecomposedPolicy
    from ..tree import parse_tree

    if not Path(path).is_file():
        raise FileNotFoundError(f"no policy file at {path}")
    tree = DecomposedPolicy.read_header(path).get("tree")
    if not isinstance(tree, list):
        raise ValueError(f"{path} is a policy file without a tree in its header")
    return parse_tree(tree, system)


def cmd_show(args: argparse.Namespace) -> int:
    """Handler of ``show``."""
    from ..plots import draw_tree
    from .common import json_text, load_system, output_path, read_tree, save_or_fallback

    out = None if args.out is None else output_path(args.out, "figure")
    system = load_system(args.system)
    tree = _policy_tree(system, args.tree) if args.tree.endswith(".npz") else read_tree(system, args.tree)
    info = describe(system, tree)
    if out is not None:
        info["picture"] = str(save_or_fallback(out, lambda path: draw_tree(system, tree, path), "tree picture"))
    if args.json:
        print(json_text(info))
    else:
        print(format_text(info))
        if args.out:
            print(f"picture: {info['picture']}")
    return 0
