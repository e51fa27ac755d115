"""Known public data sets, fetched on demand into a local folder and verified file by file.

The catalog (``data_catalog.json``, kept in the repo) names each data set's files with their
SHA-256 and size, and the address they are served from. A download goes to ``FILE.part`` and
resumes from there with an HTTP Range request; a file is moved into place only once its
checksum matches, so an interrupted or corrupted download never looks complete.

A catalog is data from elsewhere (``--catalog``): every field is checked before use, every
path it names must stay inside the data folder (no absolute path, no ``..``, no symbolic
link leading out), no more than a file's catalog size is read from the server, and every
network or protocol failure is one clear error.
"""

from __future__ import annotations

import hashlib
import http.client
import json
import os
import re
import socket
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any, Dict, List, Optional, Tuple

from tqdm.auto import tqdm

from mocapbench.errors import MocapbenchError
from mocapbench.io import OutputError, ensure_dir

CATALOG = Path(__file__).resolve().parent / "data_catalog.json"
CHUNK = 1 << 16
TIMEOUT_S = 60
URL_SCHEMES = ("http", "https")
_TEXT_FIELDS = ("title", "licence", "terms", "citation", "base_url", "target")
_SHA256 = re.compile(r"[0-9a-f]{64}")


def _one_line(text, limit: int = 200) -> str:
    """Text from a server or a file, safe to print on one line: control characters and runs
    of white space become one space, and it is cut at ``limit`` characters."""
    flat = " ".join("".join(c if c.isprintable() else " " for c in str(text)).split())
    return flat if len(flat) <= limit else flat[:limit] + "..."


def _schema_error(where: str, message: str) -> MocapbenchError:
    return MocapbenchError(f"data catalog {where}: {message}")


def _check_entry(name: str, e: Any, where: str) -> Dict[str, Any]:
    """``e`` has every field a fetch needs, of the right type; else one clear error."""
    if not isinstance(e, dict):
        raise _schema_error(where, f"data set {name!r} must be a JSON object, got {type(e).__name__}")
    for key in _TEXT_FIELDS:
        if key not in e:
            raise _schema_error(where, f"data set {name!r} has no {key!r} field")
        if not isinstance(e[key], str) or not e[key].strip():
            raise _schema_error(where, f"data set {name!r}: {key!r} must be a non-empty string, got {e[key]!r}")
    if "files" not in e:
        raise _schema_error(where, f"data set {name!r} has no 'files' field")
    files = e["files"]
    if not isinstance(files, list):
        raise _schema_error(where, f"data set {name!r}: 'files' must be a list, got {type(files).__name__}")
    for k, f in enumerate(files):
        at = f"data set {name!r}: files[{k}]"
        if not isinstance(f, dict):
            raise _schema_error(where, f"{at} must be an object with path, size and sha256")
        for key in ("path", "size", "sha256"):
            if key not in f:
                raise _schema_error(where, f"{at} has no {key!r} field")
        if not isinstance(f["path"], str):
            raise _schema_error(where, f"{at}.path must be a string, got {f['path']!r}")
        if not isinstance(f["size"], int) or isinstance(f["size"], bool) or f["size"] < 0:
            raise _schema_error(where, f"{at}.size must be a non-negative integer, got {f['size']!r}")
        if not isinstance(f["sha256"], str) or not _SHA256.fullmatch(f["sha256"]):
            raise _schema_error(where, f"{at}.sha256 must be 64 lowercase hex digits, got {f['sha256']!r}")
    return e


def load_catalog(path: Optional[os.PathLike] = None) -> Dict[str, Any]:
    p = Path(path) if path else CATALOG
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise MocapbenchError(f"cannot read data catalog {p}: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("datasets"), dict):
        raise _schema_error(str(p), "needs a top-level object with a 'datasets' object")
    for name, e in doc["datasets"].items():
        _check_entry(name, e, str(p))
    return doc["datasets"]


def entry(name: str, catalog: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    catalog = catalog if catalog is not None else load_catalog()
    if name not in catalog:
        raise MocapbenchError(f"unknown data set {name!r}; known: {', '.join(sorted(catalog))}")
    return _check_entry(name, catalog[name], "entry")


def confined(base: Path, rel: str, what: str, jail: Optional[Path] = None) -> Path:
    """``base / rel`` when it stays inside ``jail`` (default ``base``): ``rel`` relative (no
    drive, no leading slash), without ``..`` or backslashes, and no symbolic link on the way
    leading out of ``jail``; else a MocapbenchError naming ``what``."""
    if not rel or "\x00" in rel or "\\" in rel:
        raise MocapbenchError(f"{what} {rel!r} is not a plain relative path")
    pure = PurePosixPath(rel)
    if pure.is_absolute() or PureWindowsPath(rel).drive or rel.startswith("~"):
        raise MocapbenchError(f"{what} {rel!r} is absolute; catalog paths are relative to the data folder")
    if ".." in pure.parts:
        raise MocapbenchError(f"{what} {rel!r} climbs out with '..'; catalog paths stay inside the data folder")
    jail = Path(base if jail is None else jail)
    top = Path(os.path.realpath(jail))
    path = Path(base) / pure
    real = Path(os.path.realpath(path))
    if real != top and top not in real.parents:
        raise MocapbenchError(f"{what} {rel!r} leads outside {jail} (through a symbolic link, to {real}); "
                              "refused")
    return path


def _files(e: Dict[str, Any], dest: Path) -> Tuple[Path, List[Tuple[Dict[str, Any], Path]]]:
    """The data set's folder and [(catalog file, its path)], every path confined in ``dest``."""
    root = confined(Path(dest), e["target"], "catalog target")
    return root, [(f, confined(root, f["path"], "catalog path", jail=dest)) for f in e["files"]]


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def status(name: str, dest: Path, catalog=None, verify: bool = False) -> Dict[str, int]:
    """How many of a data set's files are present (and, with verify, intact) under dest."""
    e = entry(name, catalog)
    _, files = _files(e, dest)
    present = partial = bad = 0
    for f, p in files:
        if p.is_file():
            if p.stat().st_size != f["size"] or (verify and sha256_of(p) != f["sha256"]):
                bad += 1
            else:
                present += 1
        elif p.with_name(p.name + ".part").exists():
            partial += 1
    return {"files": len(files), "present": present, "partial": partial, "bad": bad}


def _open_part(part: Path, append: bool):
    """The partial download, opened without following a symbolic link planted in its place."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC) | getattr(os, "O_NOFOLLOW", 0)
    try:
        return os.fdopen(os.open(part, flags, 0o666), "ab" if append else "wb")
    except OSError as exc:
        raise OutputError(f"cannot write {part}: {exc.strerror or exc}", part) from None


def _download(url: str, part: Path, expected_size: int, bar) -> None:
    """Fetch ``url`` into ``part`` (resuming it), reading at most ``expected_size`` bytes in
    all; every network or protocol failure is one MocapbenchError."""
    have = part.stat().st_size if part.exists() else 0
    if have > expected_size:  # a bigger partial file cannot be a prefix of the real one
        part.unlink()
        have = 0
    if have == expected_size:  # complete (a checksum decides whether it is right)
        bar.update(have)
        return
    request = urllib.request.Request(url, headers={"Range": f"bytes={have}-"} if have else {})
    again = "; run the same command again to resume"
    try:
        with urllib.request.urlopen(request, timeout=TIMEOUT_S) as resp:
            if have and resp.status != 206:  # the server ignored the range: start over
                have = 0
            left = expected_size - have
            with _open_part(part, append=bool(have)) as out:
                bar.update(have)
                while left > 0:  # never more than the catalog's size, whatever the server sends
                    block = resp.read(min(CHUNK, left))
                    if not block:
                        break
                    try:
                        out.write(block)
                    except OSError as exc:
                        raise OutputError(f"cannot write {part}: {exc.strerror or exc}", part) from None
                    left -= len(block)
                    bar.update(len(block))
    except urllib.error.HTTPError as exc:
        if exc.code == 416 and have == expected_size:  # already complete
            return
        raise MocapbenchError(f"download of {url} failed: HTTP {exc.code} {_one_line(exc.reason)}") from None
    except urllib.error.URLError as exc:
        raise MocapbenchError(f"download of {url} failed: {_one_line(exc.reason)}{again}") from None
    except http.client.HTTPException as exc:  # BadStatusLine, IncompleteRead, LineTooLong, ...
        raise MocapbenchError(f"download of {url} failed: the server's answer is broken "
                              f"({type(exc).__name__}: {_one_line(exc)}){again}") from None
    except (TimeoutError, socket.timeout):
        raise MocapbenchError(f"download of {url} failed: no answer within {TIMEOUT_S} s{again}") from None
    except OSError as exc:  # connection reset and the like
        raise MocapbenchError(f"download of {url} failed: {_one_line(exc.strerror or exc)}{again}") from None
    got = part.stat().st_size
    if got < expected_size:
        raise MocapbenchError(f"download of {url} stopped after {got:,} of {expected_size:,} bytes{again}")


def _base_url(url: str) -> str:
    scheme = urllib.parse.urlsplit(url).scheme.lower()
    if scheme not in URL_SCHEMES:
        raise MocapbenchError(f"data address {url!r} must be http:// or https://")
    return url.rstrip("/") + "/"


def fetch(name: str, dest: Path, catalog=None, base_url: Optional[str] = None, progress: bool = True,
          echo=print) -> List[Path]:
    """Download every missing or damaged file of ``name`` into ``dest/<target>``; verify all.
    Every path stays inside ``dest`` (see :func:`confined`)."""
    e = entry(name, catalog)
    base = _base_url(base_url or e["base_url"])
    root, files = _files(e, dest)
    echo(f"{e['title']}\nLicence: {e['licence']}. {e['terms']}\nCite: {e['citation']}\n")
    todo = []
    for f, p in files:
        if p.is_file() and p.stat().st_size == f["size"] and sha256_of(p) == f["sha256"]:
            continue
        todo.append((f, p))
    total = sum(f["size"] for f, _ in todo)
    done: List[Path] = []
    with tqdm(total=total, unit="B", unit_scale=True, desc=name, disable=not progress or not todo) as bar:
        for f, target in todo:
            ensure_dir(target.parent)
            confined(root, f["path"], "catalog path", jail=dest)  # again: no link planted meanwhile
            part = target.with_name(target.name + ".part")
            _download(base + urllib.parse.quote(f["path"]), part, f["size"], bar)
            digest = sha256_of(part)
            if digest != f["sha256"]:
                part.unlink()
                raise MocapbenchError(f"{f['path']}: checksum mismatch (got {digest[:12]}..., catalog has "
                                      f"{f['sha256'][:12]}...); the damaged download was removed")
            try:
                os.replace(part, target)
            except OSError as exc:
                raise OutputError(f"cannot write {target}: {exc.strerror or exc}", target) from None
            done.append(target)
    echo(f"{name}: {len(files)} files verified in {root} ({len(done)} downloaded)")
    return done


def catalog_entry_for(folder: Path, patterns=("**/*",)) -> List[Dict[str, Any]]:
    """The ``files`` list of a catalog entry for a local copy of a data set (for maintainers)."""
    folder = Path(folder)
    files = sorted({p for pat in patterns for p in folder.glob(pat) if p.is_file()})
    return [{"path": p.relative_to(folder).as_posix(), "size": p.stat().st_size, "sha256": sha256_of(p)}
            for p in files]
