"""The design's folder: ``design.json`` (every stage, rewritten atomically as each one and each solve finishes),
the candidates' policies under ``policies/``, the chosen ``policy.npz``, ``report.md`` and its figures."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..exhaustive_search import fingerprint as exhaustive_fingerprint
from ..fileformat import format_tag, json_value
from ..io import write_bytes_atomic, write_json_atomic
from ..systems.problem import ControlProblem

__all__ = ["FORMAT", "DesignFolder", "design_fingerprint"]

#: The format tag of ``design.json``.
FORMAT = format_tag("design", 1)


def design_fingerprint(system: ControlProblem) -> str:
    """A hash of the system's definition (as the exhaustive search's), its solver defaults and its heuristic: a
    resumed design must be of the same system."""
    digest = hashlib.sha256(exhaustive_fingerprint(system).encode())
    digest.update(repr((sorted(system.solver_defaults.items()), system.heuristic)).encode())
    return digest.hexdigest()[:32]


class DesignFolder:
    """The files of one design run under ``root``."""

    STATE = "design.json"

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    @property
    def state_path(self) -> Path:
        """``design.json``."""
        return self.root / self.STATE

    def path(self, relative: str) -> Path:
        """A file of the design, from its path relative to the folder."""
        return self.root / relative

    def check_writable(self) -> None:
        """Make the folder (and ``policies/``) and refuse, before any work, one that cannot be written.

        Raises
        ------
        OSError
            When a file is in the way or the folder is not writable (naming it).
        """
        if self.root.exists() and not self.root.is_dir():
            raise NotADirectoryError(f"design folder {str(self.root)!r} is a file, not a folder")
        try:
            (self.root / "policies").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(f"design folder {str(self.root)!r} cannot be made: {exc.strerror or exc}") from None
        for folder in (self.root, self.root / "policies"):
            if not os.access(folder, os.W_OK | os.X_OK):
                raise PermissionError(f"design folder {str(folder)!r} is not writable")

    def has_design(self) -> bool:
        """Whether the folder holds a ``design.json``."""
        return self.state_path.is_file()

    def read(self) -> dict:
        """The recorded ``design.json``.

        Raises
        ------
        FileNotFoundError
            When there is none.
        ValueError
            When it is not a design file (wrong or missing format tag, bad JSON).
        """
        if not self.state_path.is_file():
            raise FileNotFoundError(f"no design to resume in {str(self.root)!r} (no {self.STATE})")
        try:
            data = json.loads(self.state_path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{self.state_path} is not a design file ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT["format"]:
            raise ValueError(f"{self.state_path} is not a design file (no format {FORMAT['format']!r})")
        if data.get("version") != FORMAT["version"]:
            raise ValueError(
                f"{self.state_path} is a design file of version {data.get('version')!r}; this version reads "
                f"{FORMAT['version']}"
            )
        return data

    def write(self, document: dict) -> dict:
        """Write ``design.json`` atomically (with the format tag); returns its content as read back."""
        content = json.loads(json.dumps(json_value({**FORMAT, **document})))
        write_json_atomic(self.state_path, content)
        return content

    def save_policy(self, relative: str, policy) -> Path:
        """Write a policy atomically (a :class:`~decomp_gym.synthesis.DecomposedPolicy`)."""
        path = self.path(relative)
        path.parent.mkdir(parents=True, exist_ok=True)
        return policy.save(path)

    def copy(self, source: str, target: str) -> Path:
        """Copy the file ``source`` to ``target`` (both relative) atomically."""
        return write_bytes_atomic(self.path(target), self.path(source).read_bytes())
