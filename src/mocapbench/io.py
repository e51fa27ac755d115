"""Writing outputs: every file mocapbench writes goes through here.

:func:`write_atomic` writes one file through a temporary file in the same folder, flushed to
disk (``fsync``) and renamed into place (``os.replace``), so the target is either untouched
or complete, with the permissions ``open()`` would give it (``0666`` less the umask). An
existing file is replaced only with ``overwrite=True`` (the CLI's ``--force``); without it
the file is linked into place, which fails rather than clobber a file that appeared
meanwhile. :func:`write_all` writes several files all or nothing: every new file is staged
first, a replaced file is kept as a backup until all are in place, and a failure (or
Ctrl-C) puts every old file back and leaves no new one.

Every ``OSError`` (a folder that cannot be created or written, a full disk) becomes an
:class:`OutputError` naming the path, which the CLI prints as one line with exit status 2.
"""

from __future__ import annotations

import errno
import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator, Callable, Dict, List, Mapping, Optional, Tuple, Union

from mocapbench.errors import MocapbenchError

try:  # POSIX; elsewhere the output-folder lock falls back to an exclusive lock file
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

__all__ = ["OutputError", "OutputExistsError", "Payload", "ensure_dir", "write_atomic", "write_all"]

#: What can be written: text (UTF-8), bytes, or a callable that writes the file at the
#: path it is given (``lambda p: np.savez(p, ...)``; the path ends in the target's suffix).
Payload = Union[str, bytes, Callable[[Path], None]]


class OutputError(MocapbenchError):
    """An output could not be written; ``path`` names it."""

    def __init__(self, message: str, path=None):
        self.path = None if path is None else Path(path)
        super().__init__(message)


class OutputExistsError(OutputError):
    """An output exists and replacing it was not asked for (no ``--force``)."""

    def __init__(self, path):
        super().__init__(f"{path} already exists; pass --force to replace it", path)


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__


def _cannot(path, exc: BaseException) -> OutputError:
    return OutputError(f"cannot write {path}: {_reason(exc)}", path)


def _umask() -> int:
    try:  # Linux: read it without changing it (os.umask is process-wide and racy)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def ensure_dir(folder) -> Path:
    """Create ``folder`` and its parents if needed; :class:`OutputError` when it cannot be
    (or a file is in the way)."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"cannot create folder {folder}: a file of that name is in the way", folder) from None
    except OSError as exc:
        raise OutputError(f"cannot create folder {folder}: {_reason(exc)}", folder) from None
    return folder


def _folder_of(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def _stage(path: Path, data: Payload, make_parents: bool = True) -> Path:
    """Write ``data`` to a new temporary file next to ``path``, on disk, with the final
    permissions; return its path. Removes it on any failure."""
    folder = _folder_of(path)
    if make_parents:
        ensure_dir(folder)
    elif not folder.is_dir():
        raise OutputError(f"cannot write {path}: folder {folder} does not exist", path)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=folder)
    except OSError as exc:
        raise _cannot(path, exc) from None
    tmp = Path(name)
    try:
        if callable(data):
            os.close(fd)
            data(tmp)
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        else:
            payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
            with os.fdopen(fd, "wb") as fh:
                fh.write(payload)
                fh.flush()
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600
    except BaseException as exc:
        _remove(tmp)
        if isinstance(exc, OutputError):
            raise
        if isinstance(exc, OSError):
            raise _cannot(path, exc) from None
        raise
    return tmp


def _remove(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _sync_folder(folder: Path) -> None:
    try:  # make the rename itself durable; not every platform can open a folder
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _place_new(tmp: Path, path: Path) -> None:
    """Move ``tmp`` to ``path``, which must not exist (never clobbers one that appeared)."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise OutputExistsError(path) from None
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV, errno.EMLINK):
            raise
        if os.path.lexists(path):  # no hard links on this file system: check, then rename
            raise OutputExistsError(path) from None
        os.replace(tmp, path)
    else:
        _remove(tmp)


def write_atomic(path, data: Payload, overwrite: bool = False, make_parents: bool = True) -> Path:
    """Write ``data`` (text, bytes, or a callable writing the path it is given) to ``path``
    atomically; create missing parent folders (or, without ``make_parents``, refuse).
    Refuses an existing ``path`` unless ``overwrite`` (:class:`OutputExistsError`); any
    other failure is an :class:`OutputError`."""
    path = Path(path)
    if not overwrite and os.path.lexists(path):
        raise OutputExistsError(path)
    tmp = _stage(path, data, make_parents)
    try:
        if overwrite:
            os.replace(tmp, path)
        else:
            _place_new(tmp, path)
    except OutputError:
        raise
    except OSError as exc:
        raise _cannot(path, exc) from None
    finally:
        _remove(tmp)
    _sync_folder(_folder_of(path))
    return path


def write_all(files: Mapping[Union[str, os.PathLike], Payload], overwrite: bool = False) -> List[Path]:
    """Write every ``{path: data}`` (in order), all or nothing: either every file holds its
    new content, or every file is as it was (an old file restored, a new one absent), also
    when interrupted. Refuses before writing anything when a path exists and not
    ``overwrite``."""
    items: List[Tuple[Path, Payload]] = [(Path(p), d) for p, d in files.items()]
    paths = [p for p, _ in items]
    if len({os.path.abspath(p) for p in paths}) != len(paths):
        raise OutputError("the same output is named twice: " + ", ".join(str(p) for p in paths))
    if not overwrite:
        for p in paths:
            if os.path.lexists(p):
                raise OutputExistsError(p)
    staged: Dict[Path, Path] = {}
    backups: Dict[Path, Optional[Path]] = {}  # placed path -> its old content (None: it was new)
    done, current = False, None
    try:
        for p, d in items:
            staged[p] = _stage(p, d)
        for p in paths:
            current = p
            old = _backup(p) if overwrite and os.path.lexists(p) else None
            try:
                if overwrite:
                    os.replace(staged[p], p)
                else:
                    _place_new(staged[p], p)
            except BaseException:
                if old is not None:  # p itself is unchanged: drop the extra name only
                    _remove(old)
                raise
            backups[p] = old
            staged.pop(p)
        done = True
    except OutputError:
        raise
    except OSError as exc:
        raise _cannot(current, exc) from None
    finally:
        for tmp in staged.values():
            _remove(tmp)
        if done:
            for b in backups.values():
                if b is not None:
                    _remove(b)
        else:
            _roll_back(backups)
    for folder in {_folder_of(p) for p in paths}:
        _sync_folder(folder)
    return paths


def _backup(path: Path) -> Path:
    """A hard link to ``path``'s current content under a new name beside it (a copy where
    the file system has no hard links), kept until the new file is in place."""
    folder = _folder_of(path)
    for k in range(100):
        backup = folder / f".{path.name}.{os.getpid()}.{k}.bak"
        try:
            os.link(path, backup)
            return backup
        except FileExistsError:
            continue
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK):
                raise
            tmp = _stage(backup, Path(path).read_bytes())
            os.replace(tmp, backup)
            return backup
    raise OutputError(f"cannot keep a backup of {path}: too many stale backups beside it", path)


def _roll_back(backups: Dict[Path, Optional[Path]]) -> None:
    """Put back every old file (or remove a new one) of a failed :func:`write_all`."""
    for p, b in reversed(list(backups.items())):
        try:
            if b is None:
                if os.path.lexists(p):
                    os.unlink(p)
            else:
                os.replace(b, p)
        except OSError:
            pass


@contextlib.contextmanager
def folder_lock(folder) -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (created if needed) for the duration: a second
    run writing into the same output folder fails at once with a clear message instead of
    interleaving its files with the first's. The lock is released when the process ends,
    however it ends."""
    folder = ensure_dir(folder)
    lock_path = folder / ".mocapbench.lock"
    busy = OutputError(f"{folder} is in use by another mocapbench run (lock {lock_path}); "
                       "wait for it or choose another output folder", lock_path)
    if fcntl is None:  # pragma: no cover - not POSIX: a lock file that exists while we run
        try:
            fd = os.open(lock_path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            raise busy from None
        except OSError as exc:
            raise _cannot(lock_path, exc) from None
        try:
            yield folder
        finally:
            os.close(fd)
            _remove(lock_path)
        return
    try:
        fh = open(lock_path, "a+")
    except OSError as exc:
        raise _cannot(lock_path, exc) from None
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise busy from None
        yield folder
    finally:
        fh.close()
