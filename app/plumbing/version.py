"""This package's version and git commit, and the installed versions of its dependencies:
what ``slung --version`` prints and every flight log's metadata records."""

from __future__ import annotations

import importlib.metadata as _im
import platform
import subprocess
from pathlib import Path

#: the checkout this package runs from (an editable install or a clone on the path)
ROOT = Path(__file__).resolve().parents[2]


def dist_version(name: str) -> str | None:
    """The installed version of distribution ``name``; None when it is not installed."""
    try:
        return _im.version(name)
    except _im.PackageNotFoundError:
        return None


def git_commit() -> str | None:
    """The commit of the checkout this package runs from (``-dirty`` when tracked files
    changed); None outside a git checkout or without git."""
    if not (ROOT / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5)
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def versions(autopilot: str | None = None) -> dict:
    """Versions of this package (and its git commit when run from a checkout), mavsdk, the
    libraries the log depends on, Python, and the autopilot's reported version (if known)."""
    return {"slung": dist_version("slung"), "slung_git": git_commit(), "mavsdk": dist_version("mavsdk"),
            "numpy": dist_version("numpy"), "mcap": dist_version("mcap"),
            "foxglove_sdk": dist_version("foxglove-sdk"), "python": platform.python_version(),
            "autopilot": autopilot}


def version_line() -> str:
    """``slung 0.1.0 (commit 1a2b3c4d5e6f, Python 3.11.9, mavsdk 4.0.1)``."""
    v = versions()
    commit = v["slung_git"]
    where = f"commit {commit[:12]}{'-dirty' if commit.endswith('-dirty') else ''}" if commit else \
        "commit unknown: not run from a git checkout"
    return f"slung {v['slung'] or 'unknown (not installed)'} ({where}, Python {v['python']}, mavsdk {v['mavsdk']})"
