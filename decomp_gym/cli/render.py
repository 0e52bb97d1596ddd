"""``decomp-gym render SYSTEM --out frame.png``: save one frame of a robot's MuJoCo env.

Wire it into the CLI with :func:`add_render_parser`; the handler is set as ``handler`` on the
parsed arguments, as for the other sub-commands. MuJoCo is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from .._validate import is_int
from .common import seed

#: Largest frame side in pixels (an offscreen buffer of 8192 x 8192 RGB is 200 MB).
MAX_PIXELS = 8192

__all__ = ["add_render_parser", "render_command", "render_frame", "MAX_PIXELS"]


def add_render_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``render`` sub-command to ``subparsers`` (from ``ArgumentParser.add_subparsers``).

    Returns
    -------
    argparse.ArgumentParser
        The new sub-parser; its ``handler`` default is :func:`render_command`.
    """
    p = subparsers.add_parser(
        "render",
        help="save a PNG frame of a robot's MuJoCo env",
        description=(
            "Render one frame of a robot's MuJoCo control env (offscreen) and save it as a PNG.\n"
            "The state is the goal unless --state or --seed is given.\n\n"
            "examples:\n"
            "  decomp-gym render biped --out biped.png\n"
            "  decomp-gym render quadcopter --seed 3 --out quad.png\n"
            "  decomp-gym render cartpole --state '[0, 0, 2.5, 0]' --out cartpole.png"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "system", help="a system with an env (biped, manipulator, quadcopter, cartpole, or module:attribute)"
    )
    p.add_argument("--out", default="frame.png", help="output PNG file (default: frame.png)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--state", help="spec state as a JSON list, in the system's state order (default: the goal)")
    group.add_argument("--seed", type=seed, help="draw the state as the env's reset does, with this seed")
    p.add_argument("--n-links", type=int, default=4, choices=(2, 3, 4), help="manipulator links (default: 4)")
    p.add_argument("--width", type=int, default=640, help="frame width in pixels (default: 640)")
    p.add_argument("--height", type=int, default=480, help="frame height in pixels (default: 480)")
    p.add_argument("--camera", help="model camera name (default: the env's)")
    p.set_defaults(handler=render_command)
    return p


def _default_headless_gl() -> None:
    """Use EGL for offscreen rendering on a Linux machine without a display, unless MUJOCO_GL is set."""
    if "MUJOCO_GL" in os.environ or not sys.platform.startswith("linux"):
        return
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def _parse_state(text: str) -> list[float]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--state must be a JSON list of numbers, got {text[:80]!r}: {exc.msg}") from None
    except RecursionError:
        raise ValueError("--state must be a JSON list of numbers; got one nested too deeply") from None
    if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ValueError(f"--state must be a JSON list of numbers, got {text!r}")
    return [float(v) for v in value]


def render_frame(
    system,
    *,
    state=None,
    seed: int | None = None,
    n_links: int = 4,
    width: int = 640,
    height: int = 480,
    camera: str | None = None,
):
    """One RGB frame of ``system``'s env at ``state`` (default: the goal), shape ``(height, width, 3)``.

    ``system`` is a ``ControlProblem`` or a name for :func:`~decomp_gym.cli.common.load_system` (``n_links``
    applies to ``"manipulator"`` only). Its env is the one its closed loop runs in,
    :func:`~decomp_gym.closedloop.env_factory`, seen through ``camera`` or else ``system.camera`` or else the
    env's default camera.

    Raises
    ------
    ValueError
        For an unknown system, a system without an env, an env that cannot be made (MuJoCo missing or broken, an
        unknown camera), or an invalid state (the env's validation message).
    """
    from .common import load_system

    if isinstance(system, str):
        system = load_system(system, n_links=n_links) if system == "manipulator" else load_system(system)
    if system.env_id is None:
        raise ValueError(f"system {system.name!r} has no env to render (its ControlProblem has env_id=None)")
    for name, size in (("width", width), ("height", height)):
        if not is_int(size) or not 1 <= size <= MAX_PIXELS:
            raise ValueError(f"{name} must be an integer from 1 to {MAX_PIXELS} pixels, got {size!r}")
    _default_headless_gl()
    from ..closedloop import env_factory

    view = {"render_mode": "rgb_array", "width": width, "height": height}
    camera = camera if camera is not None else system.camera
    if camera is not None:
        view["camera"] = camera
    env = env_factory(system, overrides=view, instead=None)()
    try:
        if state is None and seed is not None:
            env.reset(seed=seed)
        else:
            env.reset(options={"state": env.unwrapped.problem.goal if state is None else state})
        return env.render()
    finally:
        env.close()


def render_command(args: argparse.Namespace) -> int:
    """Handler of ``decomp-gym render``: write the PNG atomically and print its path."""
    from .common import output_path, save_or_fallback

    out = output_path(args.out)
    if out.suffix.lower() != ".png":
        raise ValueError(f"--out must name a .png file, got {str(out)!r}")
    state = None if args.state is None else _parse_state(args.state)
    frame = render_frame(
        args.system,
        state=state,
        seed=args.seed,
        n_links=args.n_links,
        width=args.width,
        height=args.height,
        camera=args.camera,
    )
    import matplotlib.image

    from ..io import atomic_path

    def write(path) -> None:
        with atomic_path(path, suffix=".png") as tmp:
            matplotlib.image.imsave(tmp, frame, format="png")

    save_or_fallback(out, write, "frame")
    print(out)
    return 0
