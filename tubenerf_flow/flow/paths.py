"""Paths the user gives (``--store``, ``--project``, a config file, a flight), checked before anything
follows them: a blank value, a symbolic link loop or a link to nothing anywhere on the way is refused
with one line naming the path, never resolved into a traceback or followed into a folder made for it.
Also what a full disk (ENOSPC) is reported with: the path not written, the free space, the fix."""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from pathlib import Path


class PathError(Exception):
    """A path the user gave cannot be used: names the option, the path and the fix."""


def check_blank(value: str, what: str) -> str:
    """``value`` of ``what`` (an option or a variable), refused when empty or only blanks."""
    if not value.strip():
        raise PathError(f"{what} {value!r}: an empty value; give one, or leave {what} out")
    return value


def working_folder(what: str) -> Path:
    """The working folder, or a refusal where it was deleted under this shell (``what``: the option
    that could be given as an absolute path instead)."""
    try:
        return Path.cwd()
    except FileNotFoundError:
        raise PathError(f"the working folder no longer exists (it was deleted while this shell was in it), so "
                        f"{what} cannot be found from it; cd into an existing folder, or give {what} as an absolute "
                        "path") from None


def check_user_path(value: str | os.PathLike, what: str) -> Path:
    """The absolute, resolved path ``value`` names (it need not exist yet), after refusing a blank
    value, a name with a control character or blanks at either end (a pasted newline), and any link
    on the way that loops or leads nowhere (``what`` names the option in messages)."""
    text = check_blank(os.fspath(value), what)
    if text != text.strip() or any(ord(c) < 32 or c == "\x7f" for c in text):
        raise PathError(f"{what} {text!r}: a path with a control character or blanks at an end (a pasted "
                        "newline?); give it without them")
    try:
        p = Path(text).expanduser()
    except RuntimeError:  # ~user of no such user, or no home at all
        raise PathError(f"{what} {text}: {text.split('/')[0]} names no home folder here; give the path without it") from None
    p = p if p.is_absolute() else working_folder(what) / p
    try:
        return Path(os.path.realpath(p, strict=True))
    except OSError:
        pass  # something on the way is missing, a loop, or a link to nothing: find which
    cur = Path(p.anchor)
    for part in p.parts[1:]:
        cur = cur / part
        try:
            st = os.lstat(cur)
        except OSError as e:
            if e.errno == errno.ENAMETOOLONG:
                raise PathError(f"{what} {text}: a name of {len(part)} characters, longer than the file system "
                                "allows (255 bytes a name); give a shorter path") from None
            break  # missing (a new path), below a file, or not searchable: the caller's checks say which
        if stat.S_ISLNK(st.st_mode):
            _check_link(cur, text, what)
    return p.resolve()


def _check_link(link: Path, text: str, what: str) -> None:
    try:
        os.stat(link)
    except OSError as e:
        where = f"{what} {text}" + ("" if str(link) in (text, os.path.abspath(text)) else f": {link}")
        if e.errno == errno.ELOOP:
            raise PathError(f"{where}: a symbolic link loop (it leads back to itself); point it at a real "
                            "file or folder, or pass another path") from None
        if e.errno in (errno.ENOENT, errno.ENOTDIR):
            raise PathError(f"{where}: a link to {os.readlink(link)}, which does not exist (a link to nothing is "
                            "never followed); create its target, or pass the real path") from None


def entry_kind(path: str) -> str | None:
    """``"file"`` (regular), ``"folder"``, None (nothing there), or what else it is: a link loop, a link to
    nothing, a FIFO… (never read: a FIFO would block). A loop above ``path`` is None: it is named itself."""
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        if not os.path.islink(path):
            return None if e.errno in (errno.ENOENT, errno.ENOTDIR, errno.ELOOP) else f"unreadable ({e.strerror})"
        return "a symbolic link loop" if e.errno == errno.ELOOP else f"a link to nothing ({os.readlink(path)})"
    if stat.S_ISREG(mode):
        return "file"
    if stat.S_ISDIR(mode):
        return "folder"
    return {stat.S_IFIFO: "a FIFO", stat.S_IFSOCK: "a socket", stat.S_IFCHR: "a device",
            stat.S_IFBLK: "a device"}.get(stat.S_IFMT(mode), "not a regular file")


def _free_bytes(path: str | os.PathLike) -> int | None:
    """Free bytes on the file system that holds ``path`` (or its nearest existing parent), None if unknown."""
    import shutil

    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def free_space(path: str | os.PathLike) -> str:
    """``'812.0 kB free'``: the free space of the file system that holds ``path``."""
    n = _free_bytes(path)
    if n is None:
        return "free space unknown"
    if n < 1000:
        return f"{n} B free"
    for unit in ("kB", "MB", "GB", "TB"):
        n /= 1000
        if n < 1000 or unit == "TB":
            break
    return f"{n:.1f} {unit} free"


NO_SPACE = (errno.ENOSPC, errno.EDQUOT)
FULL_BELOW_BYTES = 1 << 20
"""Less free space than this, and a process that died writing there is taken to have met a full disk."""


def nearly_full(path: str | os.PathLike) -> bool:
    n = _free_bytes(path)
    return n is not None and n < FULL_BELOW_BYTES


def no_space_message(path: str | os.PathLike | None, fallback: str | os.PathLike) -> str:
    """The one line a full disk ends a run with: the path not written, the free space, the fix."""
    where = path or fallback
    return (f"no space left on the device: could not write {where} ({free_space(where)} there); free space on "
            "that file system (tubenerf-flow gc removes what no profile needs) or pass --store DIR on a larger "
            "one, then rerun: the finished stages are stored")


@contextlib.contextmanager
def naming(path: str | os.PathLike):
    """Re-raise an ``OSError`` that names no file (a failed ``write()``, as on a full disk) naming ``path``."""
    try:
        yield
    except OSError as e:
        if e.filename is not None:
            raise
        raise OSError(e.errno, e.strerror, str(path)) from None
