"""The checks of command-line arguments that every command and benchmark shares (numbers in
range, output paths writable), each raising :class:`UsageError` with one line naming the
option; ``slung`` prints it and exits with code 2."""

from __future__ import annotations

import os
from pathlib import Path

from app.core.errors import SlungError
from app.core.validation import check_number


class UsageError(SlungError, ValueError):
    """A bad command-line argument. ``slung`` prints it as one line and exits with code 2."""


def check_option(option: str, value, **bounds) -> None:
    """:func:`app.core.validation.check_number` for a command-line option (``--duration``):
    UsageError naming the option unless ``value`` is a finite number within ``bounds``."""
    try:
        check_number(option, value, **bounds)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _nearest_existing(p: Path) -> Path:
    a = p
    while not a.exists() and a != a.parent:
        a = a.parent
    return a


def check_output_file(path: str | Path | None, option: str) -> None:
    """UsageError naming ``option`` unless a file can be written at ``path`` (None: nothing
    to check). Checked before a run so that an hour of work is not lost to a typo at the
    end: the path must not be a directory; an existing file must be writable; otherwise the
    nearest existing ancestor must be a writable directory (the missing folders are created
    at write time, as :func:`write_json` does). Nothing is created here."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option} {str(path)!r}: is a directory, not a file")
    if p.exists():
        if not os.access(p, os.W_OK):
            raise UsageError(f"{option} {str(path)!r}: the file is not writable")
        return
    _check_creatable(p, path, option)


def check_output_dir(path: str | Path | None, option: str) -> None:
    """UsageError naming ``option`` unless ``path`` is, or can be created as, a writable folder."""
    if path is None:
        return
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise UsageError(f"{option} {str(path)!r}: is a file, not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise UsageError(f"{option} {str(path)!r}: the folder is not writable")
        return
    _check_creatable(p, path, option)


def _check_creatable(p: Path, path, option: str) -> None:
    a = _nearest_existing(p.absolute().parent)
    if not a.is_dir():
        raise UsageError(f"{option} {str(path)!r}: cannot be created, {str(a)!r} is a file, not a folder")
    if not os.access(a, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {str(path)!r}: cannot be created, the folder {str(a)!r} is not writable")


#: argparse destinations that name an output file / folder, with their option, checked by
#: :func:`check_output_options` before a command runs.
OUTPUT_FILE_OPTIONS = {"json": "--json", "stats_json": "--stats-json", "foxglove_layout": "--foxglove-layout"}
OUTPUT_DIR_OPTIONS = {"out": "--out"}


def check_output_options(args) -> None:
    """Check every output path among the parsed ``args`` (see ``OUTPUT_*_OPTIONS``)."""
    for dest, option in OUTPUT_FILE_OPTIONS.items():
        check_output_file(getattr(args, dest, None), option)
    for dest, option in OUTPUT_DIR_OPTIONS.items():
        check_output_dir(getattr(args, dest, None), option)
