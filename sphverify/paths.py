"""Names and folders: what may become a file name or a heading, where a run may write, and the
temporary folders it keeps beside its output.

Every name that reaches the file system (figures, VTU files) goes through :func:`slug`, every name
that reaches a report heading through :func:`one_line`; scene names are refused at validation
unless they are already a :data:`NAME` (defence in depth: the slug still holds for names made in
Python). A run writes only inside its output folder, after :func:`check_output` has said it can;
its temporary folders sit beside that folder, named ``.sphverify-<pid>-<what>-<random>``, so a
folder left by a killed run is recognised (its process is gone) and removed by the next run that
makes one there (:func:`sweep`).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import re
import shutil
import stat
import tempfile
from pathlib import Path

__all__ = ["NAME", "PathError", "is_name", "slug", "one_line", "read_bounded", "meshio_quietly",
           "check_output",
           "check_file", "write_text", "temp_dir", "sweep", "replace_files"]

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,79}")   # a scene name: one short word
SLUG_LENGTH = 150
_KEEP = re.compile(r"[A-Za-z0-9._+-]")
_SPELL = str.maketrans({"/": "-", "=": None, "^": None})   # h/eps=4 -> h-eps4, eps=2h^2 -> eps2h2
_SYSTEM = ("/proc", "/sys", "/dev")
_TEMP = re.compile(r"\.sphverify-(\d+)-")


class PathError(ValueError):
    """A path that cannot be used as asked; one line."""


def is_name(text) -> bool:
    """True for a usable scene name: letters, digits and ``. _ - +``, at most 80 characters,
    starting with a letter or digit (so never a path, a hidden file or a second line)."""
    return isinstance(text, str) and NAME.fullmatch(text) is not None


def slug(text: str) -> str:
    """``text`` as one safe file-name component. The spelling of a path name is kept readable
    (``/`` becomes ``-``, ``=`` and ``^`` go: ``h/eps=4`` -> ``h-eps4``); letters, digits and
    ``. _ - +`` stay; anything else (whitespace, NUL, ``\\``, ...) becomes ``-``. The result is
    never empty, never starts with ``.`` or ``-`` (no ``..``, no hidden file, no option) and has
    at most ~150 characters; a name that had to be changed beyond its spelling, or shortened,
    gets 8 hex digits of its hash, so that two different names do not become the same file."""
    text = str(text)
    spelled = text.translate(_SPELL)
    kept = "".join(c if _KEEP.fullmatch(c) else "-" for c in spelled)
    out = re.sub(r"-{2,}", "-", kept).lstrip(".-")
    if out != spelled or len(out) > SLUG_LENGTH or not out:
        digest = hashlib.sha1(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
        out = f"{out[:SLUG_LENGTH]}-{digest}".lstrip("-")
    return out


def one_line(text, limit: int = 300) -> str:
    """``text`` as one printable line of at most ``limit`` characters: control characters
    (newline, NUL, escape, ...) become ``\\n``-style escapes, so a name can neither start a
    new line of a report or a message nor hide anything in one."""
    text = str(text)
    out = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return out if len(out) <= limit else out[: limit - 3] + "..."


def read_bounded(path: str | Path, max_bytes: int, what: str) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; PathError (one line) for anything
    else — a missing path, a folder, a device such as /dev/zero, a FIFO (never opened, so never
    waited on), a file that is too large (never read whole)."""
    path = Path(path)
    a = "an" if what[:1] in "aeiou" else "a"
    try:
        info = path.stat()
    except FileNotFoundError:
        raise PathError(f"{path}: no such {what}") from None
    except OSError as e:
        raise PathError(f"{path}: cannot read the {what} ({e.strerror})") from None
    if stat.S_ISDIR(info.st_mode):
        raise PathError(f"{path}: is a folder, not {a} {what}")
    if not stat.S_ISREG(info.st_mode):
        raise PathError(f"{path}: not a regular file (a device, FIFO or socket), not {a} {what}")
    if info.st_size > max_bytes:
        raise PathError(f"{path}: {info.st_size / 1e6:.3g} MB, larger than {a} {what} can be "
                        f"(limit {max_bytes / 1e6:g} MB)")
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise PathError(f"{path}: cannot read the {what} ({e.strerror})") from None
    if len(data) > max_bytes:
        raise PathError(f"{path}: larger than a {what} can be (limit {max_bytes / 1e6:g} MB)")
    return data


@contextlib.contextmanager
def meshio_quietly():
    """A block that reads a file with meshio (and converts it): meshio prints to the terminal
    and calls sys.exit on some unreadable files (an unknown format, a VTU that is not XML), so
    here what it says is kept, and any failure is one PathError line: what meshio said, else
    the first line of the exception."""
    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            yield
    except (Exception, SystemExit) as exc:
        text = str(exc).strip()
        why = " ".join(said.getvalue().split()) or (text.splitlines()[0] if text else
                                                     type(exc).__name__)
        raise PathError(one_line(why)) from None


def check_output(out: str | Path, folders: tuple[str, ...] = (), files: tuple[str, ...] = (),
                 label: str = "--out") -> Path:
    """Refuse, in one PathError line, an output folder a run could not write to the end: an
    existing file, a place under /proc, /sys or /dev, a folder (or the nearest existing folder
    above it) that is not writable; and inside it, an entry the run replaces that is of the
    wrong kind — one of ``folders`` that is a file or a symbolic link (a link would lead the
    clean-up outside the folder), one of ``files`` that is a folder. ``label`` names the folder
    in the message (the option that gave it). Returns the resolved path; nothing is created."""
    given = Path(out)
    path = given.resolve()
    if any(path == Path(s) or Path(s) in path.parents for s in _SYSTEM):
        raise PathError(f"{label} {given}: a system folder ({path}), not a place for results")
    if path.exists() and not path.is_dir():
        raise PathError(f"{label} {given}: is a file, not a folder")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise PathError(f"{label} {given}: {probe} is a file, not a folder")
    parent = path.parent if path.exists() else probe
    for place in dict.fromkeys((path if path.exists() else probe, parent)):
        if not os.access(place, os.W_OK | os.X_OK):
            raise PathError(f"{label} {given}: cannot write to {place}")
    for name in folders:
        p = path / name
        if p.is_symlink() or (p.exists() and not p.is_dir()):
            raise PathError(f"{label} {given}: {p} is not a plain folder (a file or a link)")
    for name in files:
        if (path / name).is_dir():
            raise PathError(f"{label} {given}: {path / name} is a folder, not a file")
    return path


def check_file(path: str | Path) -> Path:
    """Refuse, in one PathError line, an output file that could not be written: a folder, a
    place under /proc, /sys or /dev, a missing or unwritable folder to put it in. Returns the
    resolved path; nothing is created."""
    given = Path(path)
    target = given.resolve()
    if any(target == Path(s) or Path(s) in target.parents for s in _SYSTEM):
        raise PathError(f"{given}: a system path, not a place for a file")
    if target.is_dir():
        raise PathError(f"{given}: is a folder, not a file")
    if not target.parent.is_dir():
        raise PathError(f"{given}: no folder {target.parent} to write it in")
    if not os.access(target.parent, os.W_OK | os.X_OK):
        raise PathError(f"{given}: cannot write to {target.parent}")
    return target


def write_text(path: str | Path, text: str) -> None:
    """Write a file whole or not at all: to a temporary name beside it, then moved into place."""
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.resolve().parent, prefix=f".{target.name}.")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _alive(pid: int) -> bool:
    """True while process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def sweep(parent: str | Path) -> list[Path]:
    """Remove the temporary folders of runs that are gone (``.sphverify-<pid>-...`` in
    ``parent`` whose process no longer exists): what a killed run could not clean up."""
    removed = []
    try:
        entries = list(Path(parent).iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _TEMP.match(p.name)
        if m and p.is_dir() and not p.is_symlink() and not _alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def temp_dir(out: str | Path, what: str) -> Path:
    """A new temporary folder beside the output folder ``out`` (same file system, so its
    contents can be renamed into place), named ``.sphverify-<pid>-<what>-<random>``; stale ones
    of dead runs there are swept first. The caller removes it (``shutil.rmtree`` in a
    ``finally``)."""
    parent = Path(out).resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    sweep(parent)
    return Path(tempfile.mkdtemp(prefix=f".sphverify-{os.getpid()}-{slug(what)}-", dir=parent))


def replace_files(new: Path, folder: Path, pattern: str) -> None:
    """Move the files of ``new`` into ``folder`` in place of its files matching ``pattern``
    (what an earlier run put there; anything else in it stays). A link or file named
    ``folder`` is replaced by a folder, never followed."""
    if folder.is_symlink() or (folder.exists() and not folder.is_dir()):
        folder.unlink()
    folder.mkdir(exist_ok=True)
    for old in folder.glob(pattern):
        if old.is_file() or old.is_symlink():
            old.unlink()
    for item in new.iterdir():
        os.replace(item, folder / item.name)
