"""Output paths: checked before any work, folders made when needed, and what a failed run wrote
removed again.

Every command names every file it will write up front (outputs, side files, ``--report``,
journals) and calls :func:`check_outputs` before loading anything; :class:`OutputRun` then makes
the missing folders, records what the run writes, and on any failure (an error, Ctrl-C, SIGTERM)
removes the files and the folders this run created, so a failing ``--report`` never leaves the
export behind.

Outputs are only ever regular files (or folders this run makes): an existing device node, FIFO,
socket or symbolic link at an output path is refused before any work (run as root, ``--report
/dev/null`` would otherwise replace the system's ``/dev/null``), no output may be an input, and a
batch's outputs stay inside its output folder on resolved paths (a symlinked subfolder cannot lead
them out).
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import stat
from pathlib import Path
from typing import Iterable, Iterator

from mhr_cli.errors import InvalidOutput, short_value

PARAM_SUFFIXES = (".npz", ".json")   # MHR parameter files (what eval, fit, convert and animate write)
MAX_NAME_BYTES = 255  # a file name's limit on every common file system


def short_name(name: str, limit: int = 80) -> str:
    """``name`` if its UTF-8 form fits ``limit`` bytes, else a recognisable, unique shortening
    (its start and a digest): the part of temporary names derived from the output's name."""
    data = name.encode("utf-8", "surrogateescape")
    if len(data) <= limit:
        return name
    digest = hashlib.sha1(data).hexdigest()[:10]
    head = data[: limit - 11].decode("utf-8", "ignore")
    return f"{head}~{digest}"


def check_path_text(path: Path, what: str = "output") -> None:
    """A path the file system can hold: no NUL byte, no component over 255 bytes."""
    text = str(path)
    if "\x00" in text:
        raise InvalidOutput(f"{short_value(text)}: the {what} path contains a NUL byte")
    for part in Path(text).parts:
        if len(part.encode("utf-8", "surrogateescape")) > MAX_NAME_BYTES:
            raise InvalidOutput(f"{short_value(text)}: the {what} name '{short_name(part, 40)}' is longer than "
                                f"{MAX_NAME_BYTES} bytes")


def shown_path(path: Path) -> Path:
    """``path`` as the user named it: a private staging folder of the batch engines
    (``.NAME.mhr-…``, whose contents are published beside it) dropped from it."""
    parts = Path(path).parts
    kept = [p for p in parts if not (p.startswith(".") and ".mhr-" in p)]
    return Path(*kept) if kept and len(kept) != len(parts) else Path(path)


def _existing_ancestor(folder: Path) -> Path:
    p = folder
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def special_kind(path: Path) -> str | None:
    """What non-regular thing is at ``path`` (not following a final symlink): 'symbolic link',
    'device node', 'FIFO', 'socket', or None (a regular file, a folder, or nothing)."""
    try:
        mode = os.lstat(path).st_mode
    except (OSError, ValueError):
        return None
    if stat.S_ISLNK(mode):
        return "symbolic link"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "device node"
    if stat.S_ISFIFO(mode):
        return "FIFO"
    if stat.S_ISSOCK(mode):
        return "socket"
    return None


def check_regular_target(path: Path, what: str = "output") -> None:
    """Refuse to replace anything but a regular file (or nothing) at ``path``."""
    kind = special_kind(Path(path))
    if kind is not None:
        raise InvalidOutput(f"{path}: is a {kind}, not a regular file ({what}); outputs are only written as "
                            "regular files: remove it or choose another name")


def check_output(path: Path, what: str = "output", suffixes: tuple[str, ...] | None = None,
                 inputs: Iterable[Path | None] = ()) -> None:
    """Fail before any work if ``path`` cannot be written: another suffix than ``suffixes`` (when
    given), a folder in its place, a file where a folder must be, a folder without write permission
    (missing folders are made later), a device node, FIFO, socket or symbolic link in its place, or
    one of ``inputs``."""
    path = Path(path)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise InvalidOutput(f"{path}: unsupported output type '{path.suffix}' (use {', '.join(suffixes)})")
    inputs = [p for p in inputs if p is not None]
    if inputs:
        check_outputs([(path, what)], inputs)
        return
    check_path_text(path, what)
    check_regular_target(path, what)
    if path.is_dir():
        raise InvalidOutput(f"{path}: is a folder, not a file ({what})")
    folder = path.parent if str(path.parent) else Path(".")
    base = _existing_ancestor(folder)
    if not base.is_dir():
        raise InvalidOutput(f"{path}: '{base}' is a file, not a folder ({what})")
    if not os.access(base, os.W_OK | os.X_OK):
        raise InvalidOutput(f"{path}: folder '{base}' is not writable ({what})")
    if path.exists() and not os.access(path, os.W_OK) and not os.access(folder, os.W_OK):
        raise InvalidOutput(f"{path}: cannot be replaced ({what})")


def check_outputs(paths: Iterable[tuple[Path, str]], inputs: Iterable[Path | None] = ()) -> None:
    """:func:`check_output` for each ``(path, what)``; two roles on one resolved path, or an output
    that is one of ``inputs`` (also through a hard link), are errors."""
    seen: dict[str, str] = {}
    ins = [Path(p) for p in inputs if p is not None]
    keys = {resolved(p): p for p in ins}
    for path, what in paths:
        check_output(path, what)
        key = resolved(path)
        if key in seen and seen[key] != what:
            raise InvalidOutput(f"{path}: is both the {seen[key]} and the {what}")
        seen[key] = what
        same = keys.get(key) or next((p for p in ins if _same_file(p, path)), None)
        if same is not None:
            raise InvalidOutput(f"{path}: the {what} would overwrite the input '{same}'")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def check_inside(root: Path, path: Path, where: str) -> None:
    """``path`` must be a file inside the folder ``root`` once symlinks are followed (a symlinked
    subfolder cannot take it out), and not ``root`` itself."""
    base, full = resolved(root), resolved(path)
    if full == base:
        raise InvalidOutput(f"{where}: output '{path}' is the output folder itself, not a file in it")
    if not full.startswith(base.rstrip(os.sep) + os.sep):
        raise InvalidOutput(f"{where}: output '{path}' leaves the output folder '{root}' through a symbolic "
                            "link (or pass --allow-outside)")


def check_output_folder(path: Path, why: str, file_suffixes: Iterable[str]) -> None:
    """``-o`` of a batch names a folder: a missing one named like a file (``a.glb``) is an error,
    not a folder made under that name; an existing file, or a device, FIFO, socket there too."""
    check_path_text(path, "output folder")
    kind = special_kind(path)
    if kind is not None and not (kind == "symbolic link" and path.is_dir()):
        raise InvalidOutput(f"{path}: output folder is a {kind} ({why})")
    if path.exists() and not path.is_dir():
        raise InvalidOutput(f"{path}: output folder is a file ({why})")
    if not path.exists() and path.suffix.lower() in {s.lower() for s in file_suffixes}:
        raise InvalidOutput(f"{path}: -o names a file ('{path.suffix}'), but {why}: give an output folder")


def resolved(path: Path) -> str:
    """The path as the file system will see it (symlinked folders followed), for collisions."""
    return os.path.normcase(os.path.realpath(os.path.abspath(path)))


class OutputRun:
    """The files and folders one command run writes: folders made on demand, everything removed
    again when the run fails (see the module's docstring)."""

    def __init__(self) -> None:
        self.created: list[Path] = []  # folders this run made, outermost first
        self.files: list[Path] = []

    def folder_for(self, path: Path) -> Path:
        """Make ``path``'s folder (and missing parents), remembering the ones made; the folder."""
        folder = Path(path).parent if str(Path(path).parent) else Path(".")
        missing = []
        p = folder
        while not p.exists() and p != p.parent:
            missing.append(p)
            p = p.parent
        for m in reversed(missing):
            try:
                m.mkdir()
            except FileExistsError:
                continue
            except OSError as e:
                raise InvalidOutput(f"{path}: cannot create the folder '{m}' ({e.strerror or e})") from None
            self.created.append(m)
        return folder

    def wrote(self, paths: Iterable[Path | str]) -> None:
        """Record files this run wrote (they go if the run fails)."""
        self.files += [Path(p) for p in paths]

    def undo(self) -> None:
        """Remove what the run wrote and the folders it made (if nothing else is in them)."""
        for f in self.files:
            with contextlib.suppress(OSError):
                f.unlink()
        for folder in reversed(self.created):
            with contextlib.suppress(OSError):
                folder.rmdir()
        self.files, self.created = [], []

    def remove_empty_folders(self) -> None:
        """Remove the folders this run made that stayed empty."""
        for folder in reversed(self.created):
            with contextlib.suppress(OSError):
                folder.rmdir()

    @contextlib.contextmanager
    def guard(self) -> Iterator["OutputRun"]:
        """Undo everything when the block fails in any way (errors, Ctrl-C, SIGTERM)."""
        try:
            yield self
        except BaseException:
            self.undo()
            raise


def remove_prefixed(folder: Path, prefix: str) -> int:
    """Remove the entries of ``folder`` whose names start with ``prefix`` (no globbing, so names
    with ``[``, ``*`` or ``?`` work); how many were removed."""
    removed = 0
    try:
        names = os.listdir(folder)
    except OSError:
        return 0
    for name in names:
        if name.startswith(prefix):
            p = Path(folder) / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    p.unlink()
            removed += 1
    return removed
