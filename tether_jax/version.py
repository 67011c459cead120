"""The package version (one place: pyproject.toml reads it too), and a fingerprint of
the installed code for caches keyed on it."""

import hashlib
import importlib.metadata
from pathlib import Path

__version__ = "0.2.0"


def source_fingerprint(subpackages=None, distributions=()) -> str:
    """A hash of the package's source and of other installed distributions' versions.

    For caches of results that depend on the code: a local edit or an upgrade gives a new
    fingerprint (the exported programs of `solve.exported_jit`, the FORM checkpoints of
    `reliability.analyze`).

    Args:
        subpackages: the subpackages whose .py files are hashed (e.g. ("model",
            "solve")); None: every file of the package.
        distributions: names of distributions whose installed versions are hashed
            ("absent" for one that is not installed).

    Returns:
        The sha256 hex digest (64 characters).
    """
    h = hashlib.sha256()
    for name in distributions:
        try:
            version = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            version = "absent"
        h.update(f"{name} {version};".encode())
    root = Path(__file__).resolve().parent
    folders = [root] if subpackages is None else [root / sub for sub in subpackages]
    for folder in folders:
        for f in sorted(folder.rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()
