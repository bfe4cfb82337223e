"""Output files and folders, written atomically.

A run's own files (time series, ``metrics.json``) are :mod:`quadblf.results.io`'s;
this module is what every command writes with. Every file is written to a
temporary name in the target directory and renamed into place, so an
interrupted write never leaves a partial file, and a symbolic link planted at
the destination is replaced, never followed.
A whole output folder (``quadblf reproduce``) is committed at once by
:func:`committed_folder`; :func:`ensure_dir` creates folders inside an output
folder without following a link planted there. :func:`read_input_file` reads a
file the user names (a config, a sweep, a table), refusing what is no regular file.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "write_json",
    "write_text_atomic",
    "write_bytes_atomic",
    "replace_atomic",
    "atomic_file",
    "write_figure",
    "to_jsonable",
    "check_output_dir",
    "ensure_dir",
    "check_folders",
    "check_replaceable",
    "committed_folder",
    "rewritten_folder",
    "read_input_file",
]

_UMASK = os.umask(0)
os.umask(_UMASK)


def to_jsonable(obj: Any) -> Any:
    """Convert NumPy scalars/arrays, tuples, enums and non-finite floats to JSON data.

    Non-finite floats become ``None`` (JSON has no NaN).
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [to_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "value") and obj.__class__.__class__.__name__ == "EnumType":
        return obj.value
    return obj


def read_input_file(path: str | Path, *, field: str, what: str, max_bytes: int) -> bytes:
    """The bytes of a file the user named, read only if it is a regular file.

    A FIFO (which would block until a writer comes, forever), a device
    (``/dev/zero``: endless), a socket or a folder is refused before anything
    is read: the file is opened without blocking and checked with ``fstat``
    (``stat.S_ISREG``), so it cannot be swapped between the check and the read.

    Parameters
    ----------
    path : str or Path
        The file.
    field : str
        How the user named it (``"config"``, ``"--gains"``), in the message.
    what : str
        What it should be (``"TOML file"``).
    max_bytes : int
        A larger file is refused.

    Raises
    ------
    ConfigError
        Naming ``field`` and the path: missing, unreadable, not a regular file or
        over ``max_bytes``.
    """
    from .errors import ConfigError

    p = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags)
    except OSError as exc:
        if p.is_dir():
            raise ConfigError(field, str(p), f"a {what}, not a folder") from None
        raise ConfigError(field, str(p), f"a readable {what} ({exc.strerror})") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise ConfigError(field, str(p), f"a {what}, not a folder")
        if not stat.S_ISREG(mode):
            kind = "a FIFO" if stat.S_ISFIFO(mode) else "a device or socket"
            raise ConfigError(field, str(p), f"a regular {what} (this is {kind})")
        chunks, size = [], 0
        while size <= max_bytes:  # the file may grow while it is read
            chunk = os.read(fd, min(2**20, max_bytes + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise ConfigError(field, str(p), f"a readable {what} ({exc.strerror})") from None
    finally:
        os.close(fd)
    if size > max_bytes:
        raise ConfigError(field, str(p), f"a {what} below {max_bytes:.3g} bytes")
    return b"".join(chunks)


def check_output_dir(path: str | Path, *, field: str = "--out") -> Path:
    """Check, before anything is computed or written, that ``path`` can be an output folder.

    The folder may exist (then it must be a folder we may write in) or not
    (then its nearest existing parent must be such a folder, and no component
    of the name too long for the file system). Nothing is created.

    Raises
    ------
    OutputFolderError
        A :class:`~quadblf.errors.ConfigError` naming the path and what is wrong
        with it (the command line exits with status 1).
    """
    from .errors import OutputFolderError as ConfigError

    p = Path(path)
    if str(p) == "" or "\0" in str(p):
        raise ConfigError(field, str(p), "a folder name")
    allowed = "a folder that exists or can be created, and can be written"
    probe = p.absolute()
    missing: list[str] = []
    try:
        while not probe.exists() and not probe.is_symlink():
            missing.append(probe.name)
            probe = probe.parent
        if not probe.is_dir():
            what = "not a folder" if probe == p.absolute() else f"{probe} is not a folder"
            raise ConfigError(field, str(p), f"{allowed} ({what})")
        if not os.access(probe, os.W_OK | os.X_OK):
            raise ConfigError(field, str(p), f"{allowed} ({probe} is not writable)")
        name_max = os.pathconf(probe, "PC_NAME_MAX") if hasattr(os, "pathconf") else 255
    except OSError as exc:
        raise ConfigError(field, str(p), f"{allowed} ({exc.strerror})") from None
    for name in missing:
        if len(os.fsencode(name)) > name_max:
            raise ConfigError(field, str(p), f"{allowed} (a name longer than {name_max} bytes)")
    return p


def check_folders(root: str | Path, folders: Any) -> None:
    """Refuse, creating nothing, a symbolic link or a file at any level of the output
    ``folders`` (relative paths) inside the output folder ``root``.

    What :func:`ensure_dir` refuses, checked before a command writes anything: a
    folder that does not exist yet is fine (it will be made by :func:`ensure_dir`).
    ``root`` itself may be a link (it is the user's argument).

    Raises
    ------
    OutputFolderError
        Naming the first link or file found.
    """
    from .errors import OutputFolderError

    for rel in folders:
        cur = Path(root)
        for part in Path(rel).parts:
            cur = cur / part
            if cur.is_symlink():
                raise OutputFolderError(
                    "--out",
                    str(cur),
                    "a folder, not a symbolic link (it is never followed: remove it)",
                )
            if not cur.exists():
                break
            if not cur.is_dir():
                raise OutputFolderError("--out", str(cur), "a folder (this is a file)")


def ensure_dir(path: str | Path, *, root: str | Path) -> Path:
    """Create the folder ``path`` inside the output folder ``root``, never through a link.

    ``root`` (the user's ``--out``; it may itself be a link the user gave) is
    created if needed; below it, a component of ``path`` that is a symbolic
    link (planted to send the output elsewhere) or not a folder is refused,
    never followed (:func:`check_folders`).

    Raises
    ------
    OutputFolderError
        Naming the component.
    """
    root, path = Path(root), Path(path)
    rel = Path(os.path.relpath(path.absolute(), root.absolute()))
    if rel.parts[:1] == ("..",):
        raise ValueError(f"{path} is not inside {root}")
    root.mkdir(parents=True, exist_ok=True)
    cur = root
    for part in () if rel == Path(".") else rel.parts:
        cur = cur / part
        check_folders(root, [os.path.relpath(cur, root)])
        try:
            cur.mkdir()
        except FileExistsError:
            check_folders(root, [os.path.relpath(cur, root)])  # made meanwhile: a link?
    return path


_STAGE = ".quadblf-new-"
_OLD = ".quadblf-old"


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where the
    system or the file system cannot."""
    import sys

    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), ctypes.c_uint(rename_exchange))
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def _recover(target: Path) -> None:
    """Undo what a process killed inside :func:`committed_folder` left beside ``target``
    (folders named ``.NAME.quadblf-*``, which only it creates)."""
    old = target.with_name(f".{target.name}{_OLD}")
    if old.is_dir() and not old.is_symlink():
        if not os.path.lexists(target):  # killed between the two renames: put it back
            os.rename(old, target)
        else:  # killed while removing the previous output
            shutil.rmtree(old)
    for stale in target.parent.glob(f".{target.name}{_STAGE}*"):
        if stale.is_dir() and not stale.is_symlink():
            shutil.rmtree(stale)


def check_replaceable(
    out: str | Path, *, owned: str = "manifest.json", field: str = "--out"
) -> Path:
    """Refuse an ``out`` that :func:`committed_folder` would refuse; return its real path.

    For a command that works long before it commits (``quadblf tune``): the
    refusal comes before the work. Repairs a commit a killed process left
    half done, as :func:`committed_folder` does.

    Raises
    ------
    OutputFolderError
        For an ``out`` that is a file, holds other files (no ``owned`` at its
        top), or is the working directory or one of its parents.
    """
    from .errors import OutputFolderError

    given = Path(out)
    target = Path(os.path.realpath(given))
    _recover(target)
    if target.exists():
        if not target.is_dir():
            raise OutputFolderError(field, str(given), "a folder (this is a file)")
        cwd = Path.cwd().resolve()
        if target == cwd or target in cwd.parents:
            raise OutputFolderError(
                field,
                str(given),
                "a folder other than the working directory and its parents (it is replaced "
                "as a whole)",
            )
        if any(target.iterdir()) and not (target / owned).is_file():
            raise OutputFolderError(
                field,
                str(given),
                f"a new or empty folder, or the output of an earlier run (with {owned}): it "
                "holds other files, and is replaced as a whole",
            )
    return target


@contextmanager
def committed_folder(
    out: str | Path, *, owned: str = "manifest.json", field: str = "--out"
) -> Iterator[Path]:
    """Write a whole output folder and commit it at once: the previous one or the new one.

    Yields a fresh, empty staging folder beside ``out`` (``.NAME.quadblf-new-*``).
    When the block ends normally, the staging folder takes ``out``'s place in
    one atomic step (Linux: ``renameat2(RENAME_EXCHANGE)``; elsewhere two
    renames, the second undone if it fails, and a process killed between them
    is repaired by the next call) and the previous output is removed. If the
    block raises (Ctrl-C included), the staging folder is removed and ``out``
    is left exactly as it was.

    ``out`` belongs to the command: an existing ``out`` must be empty or hold
    ``owned`` at its top (the output of an earlier run), and it is replaced as a
    whole. A link given as ``out`` is followed (it is the user's argument); a
    link inside is never followed (the new output is written into a fresh folder).
    ``field`` names ``out`` in the errors (the command's argument). A Ctrl-C
    that a library swallowed while the block ran (:func:`quadblf.interrupts.check`)
    is raised before the commit.

    Raises
    ------
    OutputFolderError
        Before anything is written, for an ``out`` that holds other files, that
        is the working directory or one of its parents, or whose parent cannot
        be written.
    """
    from .errors import OutputFolderError

    given = Path(out)
    target = check_replaceable(given, owned=owned, field=field)
    created = [p for p in reversed(target.parents) if not os.path.lexists(p)]
    for p in created:  # removed again if nothing is committed
        p.mkdir()
    stage = None
    try:
        if not os.access(target.parent, os.W_OK | os.X_OK):
            raise OutputFolderError(
                field, str(given), f"a folder in a writable folder ({target.parent} is not)"
            )
        stage = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}{_STAGE}"))
        os.chmod(stage, 0o777 & ~_UMASK)
        yield stage
        from .interrupts import check

        check()  # a Ctrl-C a library swallowed while the output was written: not committed
        _commit(stage, target)
    except BaseException as exc:
        if stage is not None and os.path.lexists(stage):
            shutil.rmtree(stage, ignore_errors=True)
            _name_as_target(exc, stage, target)
        for p in reversed(created):
            if not os.path.lexists(target):
                try:
                    p.rmdir()
                except OSError:
                    break
        raise


def _name_as_target(exc: BaseException, stage: Path, target: Path) -> None:
    """Name ``target`` where ``exc`` names the staging folder (which is gone by now): the
    user gave ``target`` (a damaged file of the folder, a full disk while writing it)."""
    from .errors import ConfigError

    def renamed(text: Any) -> Any:
        return text.replace(str(stage), str(target)) if isinstance(text, str) else text

    if isinstance(exc, ConfigError):
        exc.field, exc.value, exc.allowed = map(renamed, (exc.field, exc.value, exc.allowed))
        exc.args = tuple(renamed(a) for a in exc.args)
    elif isinstance(exc, OSError):
        exc.filename, exc.filename2 = renamed(exc.filename), renamed(exc.filename2)


@contextmanager
def rewritten_folder(
    out: str | Path, *, owned: str = "manifest.json", field: str = "--out"
) -> Iterator[Path]:
    """Rewrite part of an existing output folder and commit the whole at once.

    As :func:`committed_folder`, but the staging folder starts as a copy of
    ``out``: every file hard-linked (copied where the file system cannot link),
    so that what the block does not rewrite is kept. Every writer of this
    module replaces a file by a rename, never in place, so a file rewritten in
    the staging folder leaves the old output's copy as it was. An interruption
    leaves ``out`` exactly as it was; success replaces it with the staging folder.

    Raises
    ------
    OutputFolderError
        As :func:`committed_folder`; and for a symbolic link, FIFO, device or
        socket anywhere inside ``out`` (found before anything is rewritten).
    """
    from .errors import OutputFolderError

    with committed_folder(out, owned=owned, field=field) as stage:
        source = Path(os.path.realpath(out))
        for root, dirs, files in os.walk(source):
            here = Path(root)
            dest = stage / here.relative_to(source)
            for name in dirs + files:
                mode = os.lstat(here / name).st_mode
                if not (stat.S_ISDIR(mode) or stat.S_ISREG(mode)):
                    what = "a symbolic link" if stat.S_ISLNK(mode) else "no regular file"
                    raise OutputFolderError(
                        field,
                        str(out),
                        f"a folder of plain files and folders ({here / name} is {what})",
                    )
            for name in dirs:
                (dest / name).mkdir()
            for name in files:
                try:
                    os.link(here / name, dest / name, follow_symlinks=False)
                except OSError:  # another file system's rules (no links, too many)
                    shutil.copy2(here / name, dest / name, follow_symlinks=False)
        yield stage


def _commit(stage: Path, target: Path) -> None:
    """Put ``stage`` in ``target``'s place at once; remove what was there."""
    if not os.path.lexists(target):
        os.rename(stage, target)
        return
    old = target.with_name(f".{target.name}{_OLD}")
    if _exchange(stage, target):  # stage now holds the previous output
        os.rename(stage, old)
    else:
        os.rename(target, old)
        try:
            os.rename(stage, target)
        except BaseException:
            os.rename(old, target)
            raise
    try:  # committed: the previous output goes, even if interrupted while it goes
        shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(old, ignore_errors=True)
        raise


def _publish(tmp: str | Path, path: Path) -> None:
    """Give the finished temporary file ``tmp`` the mode of a new file and rename it onto ``path``.

    ``tempfile.mkstemp`` creates its file readable by its owner only (0600);
    every output gets the mode ``open()`` would give a new file instead
    (0666 less the umask: 0644 under the usual 022), whoever wrote it.
    """
    os.chmod(tmp, 0o666 & ~_UMASK)
    os.replace(tmp, path)


def replace_atomic(path: Path, write: Any) -> None:
    """Write a file through a temporary one in the same folder and an atomic rename.

    ``write(fh)`` fills the temporary file (opened in binary mode). The rename
    replaces whatever is at ``path`` (a symbolic link planted there is
    replaced, never followed); on any failure the temporary file is removed.
    The file gets the mode of a new file (0666 less the umask).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        _publish(tmp, path)
    except BaseException as exc:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:  # a write: name the file
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise


@contextmanager
def atomic_file(path: str | Path, *, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary file beside ``path`` for a writer that needs a file name; renamed onto
    ``path`` when the block ends.

    For the writers :func:`replace_atomic` cannot hand a file object (an
    ffmpeg process, Pillow's GIF writer): the block writes the yielded path,
    then the file gets the mode of a new file (0666 less the umask) and
    replaces ``path`` at once. If the block raises, the temporary file is
    removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or Path
        The file to write (its folder is created if needed).
    suffix : str
        End of the temporary file's name (a writer may pick its format by it).

    Yields
    ------
    Path
        The temporary file, ``.<name>.<random><suffix>`` in ``path``'s folder
        (empty, created readable by its owner only until it is published).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        _publish(tmp, path)
    except OSError as exc:
        # a writer's error names no file (Pillow on a full disk) or the temporary one:
        # name the destination, as replace_atomic does
        if exc.errno is not None and exc.filename in (None, str(tmp), name):
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    finally:
        if os.path.lexists(tmp):
            tmp.unlink()


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    replace_atomic(path, lambda fh: fh.write(data))


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file and a rename."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_figure(fig: Any, path: Path, **savefig_kwargs: Any) -> bytes:
    """Render a Matplotlib figure in the format of ``path``'s suffix and write it atomically.

    Returns the bytes written (the report embeds the PNG).
    """
    import io as _io

    buf = _io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip("."), **savefig_kwargs)
    data = buf.getvalue()
    write_bytes_atomic(path, data)
    return data


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON (atomically)."""
    write_text_atomic(path, json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n")
