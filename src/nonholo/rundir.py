"""Run directories: all one run or refused; never two runs mixed, never a silent overwrite.

Every command that writes a directory goes through this module:

- :func:`staged` (simulate, compare, paper, validate, replay): the results are written into a
  temporary sibling ``.D.partial-<pid>`` (same parent, so the rename is atomic), a
  ``manifest.json`` naming the complete set of files and the run (command, scenario, time,
  nonholo version) is written last, and the directory is renamed into place as a whole. An
  existing run is swapped out atomically (Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere two
  renames through ``.D.old-<pid>``) and then removed. A kill at any moment leaves the old run
  complete, the new run complete, or a clearly named temporary sibling.
- :func:`locked` (montecarlo, which streams into its directory so that it can resume): an
  exclusive lock on ``D/.nonholo.lock`` (:mod:`filelock`, ``flock`` on Unix: the system
  releases it when the holder dies) for the whole run, its holder (pid, host, start time,
  command) written beside it in ``.nonholo.holder.json`` for the refusal message.
- :func:`replacing` (animate, one file): written to ``.NAME.partial-<pid>SUFFIX`` in the same
  directory and ``os.replace``\\ d into place.

A directory may be written if it does not exist or is empty. One that holds a nonholo run
(its ``manifest.json`` lists every file in it; runs nested inside, such as a Monte Carlo
run's replays, have their own) is replaced only with ``overwrite``; one that holds any other
file is refused even then, naming that file.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import os
import re
import shlex
import shutil
import socket
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "HOLDER",
    "LOCK",
    "MANIFEST",
    "RunDirError",
    "check_path",
    "check_target",
    "clear_run",
    "command_line",
    "inspect",
    "locked",
    "read_manifest",
    "refusal_for",
    "replacing",
    "staged",
    "write_manifest",
]

#: Written last into a run directory: the run and its complete set of files.
MANIFEST = "manifest.json"
#: The lock file of a run directory (kept in place: waiters share its inode).
LOCK = ".nonholo.lock"
#: Who holds the lock (pid, host, start time, command), written after acquiring it.
HOLDER = ".nonholo.holder.json"
_OWN = frozenset({MANIFEST, LOCK, HOLDER})
#: Temporary siblings this module makes (a killed run leaves them, named for what they are).
_TEMP = re.compile(r"^\..+\.(partial|old)-\d+$")
_FORMAT = 1


class RunDirError(ValueError):
    """A run directory cannot be written: one line naming it, what it holds and the remedy."""


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as typed: ``nonholo <argv...>`` (``sys.argv`` when ``argv`` is None)."""
    if argv is None:
        return shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])
    return shlex.join(["nonholo", *argv])


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _write_json(path: Path, data: Any) -> None:
    from nonholo.results import atomic_write_text

    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


# ---------------------------------------------------------------------- manifest
def write_manifest(
    directory: str | os.PathLike[str],
    *,
    kind: str,
    command: str | None = None,
    scenario: str | None = None,
    files: Sequence[str] | None = None,
    complete: bool = True,
    started: str | None = None,
) -> Path:
    """Write ``directory/manifest.json`` atomically.

    Parameters
    ----------
    directory : path
        The run directory.
    kind : str
        The command that wrote it (``"simulate"``, ``"montecarlo"``, ...).
    command : str, optional
        The command line (default: this process's).
    scenario : str, optional
        The scenario file.
    files : sequence of str, optional
        The run's files, relative ``/``-separated paths; default: every file now in
        ``directory`` (nested runs, with a manifest of their own, left out).
    complete : bool
        False while a streamed run (Monte Carlo) is still writing.
    started : str, optional
        ISO time the run started (default: now).

    Returns
    -------
    Path
        The manifest.
    """
    from nonholo import __version__

    directory = Path(directory)
    names = sorted(_listing(directory) if files is None else files)
    manifest = {
        "nonholo_run": _FORMAT,
        "kind": kind,
        "complete": bool(complete),
        "command": command if command is not None else command_line(),
        "scenario": scenario,
        "started": started or _now(),
        "written": _now(),
        "nonholo": __version__,
        "files": names,
    }
    _write_json(directory / MANIFEST, manifest)
    return directory / MANIFEST


def read_manifest(directory: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The manifest of ``directory`` if it has a readable one, else None."""
    try:
        data = json.loads((Path(directory) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    if not (
        isinstance(data, dict)
        and data.get("nonholo_run") == _FORMAT
        and isinstance(data.get("files"), list)
        and all(isinstance(f, str) for f in data["files"])
    ):
        return None
    return data


def _listing(directory: Path) -> list[str]:
    """Files under ``directory`` (relative paths), without nested runs and this module's own."""
    out = []
    for entry in sorted(directory.iterdir()):
        if entry.name in _OWN:
            continue
        out += _files(directory, entry)
    return out


def _files(root: Path, entry: Path) -> list[str]:
    if entry.is_dir() and not entry.is_symlink():
        if read_manifest(entry) is not None or _TEMP.match(entry.name):
            return []  # a run of its own (or one being written)
        return [f for sub in sorted(entry.iterdir()) for f in _files(root, sub)]
    return [entry.relative_to(root).as_posix()]


def _foreign(root: Path, directory: Path, listed: set[str]) -> Path | None:
    """The first file under ``directory`` that no manifest accounts for, or None."""
    for entry in sorted(directory.iterdir()):
        if directory == root and entry.name in _OWN:
            continue
        if entry.is_dir() and not entry.is_symlink():
            if _TEMP.match(entry.name):
                continue  # a killed run's temporary sibling: ours
            nested = read_manifest(entry)
            bad = (
                _foreign(entry, entry, set(nested["files"]))
                if nested is not None
                else _foreign(root, entry, listed)
            )
            if bad is not None:
                return bad
        elif entry.relative_to(root).as_posix() not in listed:
            return entry
    return None


@dataclass(frozen=True)
class DirState:
    """What a path holds: ``"missing"``, ``"empty"``, ``"run"`` or ``"foreign"``.

    Attributes
    ----------
    kind : str
        One of the four above.
    manifest : dict or None
        The run's manifest (``"run"``).
    foreign : Path or None
        A file no manifest accounts for (``"foreign"``).
    """

    kind: str
    manifest: dict[str, Any] | None = None
    foreign: Path | None = None

    def describe(self) -> str:
        """``a nonholo simulate run (scenario x.toml, written 2025-...)`` and the like."""
        m = self.manifest or {}
        what = f"{'a' if m.get('complete', True) else 'an incomplete'} nonholo {m.get('kind')} run"
        details = [f"scenario {m['scenario']}"] if m.get("scenario") else []
        details.append(f"written {m.get('written') or m.get('started')}")
        return f"{what} ({', '.join(details)})"


def inspect(path: str | os.PathLike[str]) -> DirState:
    """Classify ``path`` for writing a run into it (see :class:`DirState`)."""
    path = Path(path)
    if not path.exists():
        return DirState("missing")
    manifest = read_manifest(path)
    bad = _foreign(path, path, set(manifest["files"]) if manifest else set())
    if bad is not None:
        return DirState("foreign", manifest, bad)
    if manifest is not None:
        return DirState("run", manifest)
    return DirState("empty")


def refusal_for(out: Path, state: DirState, overwrite: bool, hint: str = "") -> RunDirError | None:
    """The error for writing a run into ``out`` holding ``state``, or None if it may be.

    A foreign file is refused even with ``overwrite``; another run is refused without it.
    ``hint`` is appended to the remedy.
    """
    if state.kind == "foreign":
        why = (
            "no manifest.json lists it"
            if state.manifest is None
            else f"not listed in {out / MANIFEST}"
        )
        return RunDirError(
            f"--out {out}: holds {state.foreign}, which is not part of a nonholo run ({why}); "
            "a directory with other files is not replaced, even with --overwrite: choose "
            "another --out or remove them yourself"
        )
    if state.kind == "run" and not overwrite:
        return RunDirError(
            f"--out {out}: holds {state.describe()}; give --overwrite to replace it{hint}, "
            "or choose another --out"
        )
    return None


def check_target(
    out: str | os.PathLike[str], *, overwrite: bool = False, hint: str = ""
) -> DirState:
    """Refuse ``out`` before anything runs if the run could not be written there.

    Parameters
    ----------
    out : path
        The run directory to be.
    overwrite : bool
        A nonholo run there may be replaced.
    hint : str
        Appended to the remedy (``" (or --resume to complete it)"``).

    Returns
    -------
    DirState
        What ``out`` holds now.

    Raises
    ------
    RunDirError
        If ``out`` or a parent is a file or not writable, is a symbolic link, holds another
        run (without ``overwrite``) or holds files that are not a nonholo run's.
    """
    out = Path(out)
    check_path(out)
    state = inspect(out)
    refusal = refusal_for(out, state, overwrite, hint)
    if refusal is not None:
        raise refusal
    return state


def check_path(out: str | os.PathLike[str]) -> None:
    """Refuse an ``out`` that cannot become a directory: a file, a symbolic link, not writable.

    Raises
    ------
    RunDirError
        ``--out D: <what is wrong>``.
    """
    out = Path(out)
    if out.is_symlink():
        raise RunDirError(f"--out {out}: is a symbolic link; give the directory it points to")
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                what = "exists and is not a directory" if p == out else f"{p} is not a directory"
                raise RunDirError(f"--out {out}: {what}")
            if not os.access(p, os.W_OK):
                raise RunDirError(f"--out {out}: {p} is not writable")
            break
    if out.exists() and not os.access(out.parent, os.W_OK):  # the run is renamed in there
        raise RunDirError(f"--out {out}: {out.parent} is not writable")


# ---------------------------------------------------------------------- lock
def _holder_text(directory: Path) -> str:
    for _ in range(20):  # the holder writes its sidecar right after acquiring
        try:
            h = json.loads((directory / HOLDER).read_text())
            return f"pid {h['pid']} on {h['host']}, started {h['started']}: {h['command']}"
        except (OSError, ValueError, KeyError, TypeError):
            time.sleep(0.025)
    return "holder not recorded"


@contextmanager
def _lock(directory: Path, command: str | None) -> Iterator[None]:
    """Hold ``directory``'s lock (non-blocking) with its holder sidecar written."""
    from filelock import FileLock, Timeout

    lock = FileLock(str(directory / LOCK), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise RunDirError(
            f"--out {directory}: in use by another nonholo run ({_holder_text(directory)}); "
            "wait for it to finish or choose another --out"
        ) from None
    try:
        _write_json(
            directory / HOLDER,
            {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "started": _now(),
                "command": command if command is not None else command_line(),
            },
        )
        yield
    finally:
        (directory / HOLDER).unlink(missing_ok=True)
        lock.release()


@contextmanager
def locked(out: str | os.PathLike[str], *, command: str | None = None) -> Iterator[DirState]:
    """Hold an exclusive lock on the run directory ``out`` (created if missing) for a run.

    For a run that streams into its directory (Monte Carlo), which cannot be staged. A
    second run on the same directory is refused at once, naming the holder. If ``out`` did not
    exist and the run fails before writing anything, ``out`` is removed again.

    Parameters
    ----------
    out : path
        The run directory.
    command : str, optional
        The holder's command line, for the refusal message (default: this process's).

    Yields
    ------
    DirState
        What ``out`` held when the lock was taken (checked under the lock).

    Raises
    ------
    RunDirError
        ``--out D: in use by another nonholo run (pid P on HOST, started T: COMMAND); ...``.
    """
    out = Path(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        with _lock(out, command):
            yield inspect(out)
    except BaseException:
        if created and not any(p.name not in (LOCK, HOLDER) for p in out.iterdir()):
            (out / LOCK).unlink(missing_ok=True)
            try:
                out.rmdir()
            except OSError:  # another process took it meanwhile
                pass
        raise


def clear_run(directory: str | os.PathLike[str]) -> None:
    """Remove the files of the nonholo run in ``directory``, its manifest last (lock kept).

    A kill meanwhile leaves a directory whose manifest still accounts for what remains.

    Raises
    ------
    RunDirError
        If the directory holds a file that is not the run's.
    """
    directory = Path(directory)
    state = inspect(directory)
    refusal = refusal_for(directory, state, overwrite=True)
    if refusal is not None:
        raise refusal
    for entry in sorted(directory.iterdir()):
        if entry.name in _OWN:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    (directory / MANIFEST).unlink(missing_ok=True)


# ---------------------------------------------------------------------- staged writes
def _partial(out: Path, tag: str = "partial") -> Path:
    return out.parent / f".{out.name}.{tag}-{os.getpid()}"


def _exchange(a: Path, b: Path) -> bool:
    """Swap the names ``a`` and ``b`` atomically (Linux ``renameat2``); False if unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError, ImportError):
        return False
    renameat2.argtypes = [
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_uint,
    ]
    renameat2.restype = ctypes.c_int
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False  # an old kernel or a filesystem without exchange
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def _commit(tmp: Path, out: Path, overwrite: bool, command: str | None) -> None:
    """Put the complete run ``tmp`` in place of ``out``."""
    if not out.exists():
        try:
            os.rename(tmp, out)
            return
        except OSError as exc:  # another run put a directory there meanwhile
            if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                raise
    refusal = refusal_for(out, inspect(out), overwrite)  # before a lock file is put in it
    if refusal is not None:
        raise refusal
    with _lock(out, command):  # not while a Monte Carlo run streams into it
        refusal = refusal_for(out, inspect(out), overwrite)
        if refusal is not None:
            raise refusal
        if _exchange(tmp, out):
            old = tmp  # the names swapped: tmp now holds the old run
        else:  # a kill between the renames leaves both runs complete, in named siblings
            old = _partial(out, "old")
            os.rename(out, old)
            os.rename(tmp, out)
    shutil.rmtree(old, ignore_errors=True)


@contextmanager
def staged(
    out: str | os.PathLike[str],
    *,
    kind: str,
    command: str | None = None,
    scenario: str | None = None,
    overwrite: bool = False,
) -> Iterator[Path]:
    """Write a run into a temporary sibling of ``out`` and put it in place as a whole.

    Parameters
    ----------
    out : path
        The run directory.
    kind : str
        The command (for the manifest).
    command : str, optional
        Its command line (default: this process's).
    scenario : str, optional
        The scenario file (for the manifest).
    overwrite : bool
        Replace a nonholo run that is in ``out``.

    Yields
    ------
    Path
        The directory to write the run's files into (``.out.partial-<pid>``). On success the
        manifest is written into it last and it replaces ``out``; on an error it is removed.

    Raises
    ------
    RunDirError
        From :func:`check_target`, at entry and again when the run is put in place.
    """
    out = Path(out)
    check_target(out, overwrite=overwrite)
    started = _now()
    tmp = _partial(out)
    if tmp.exists():  # left by a killed process that had this pid
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    keep = False
    try:
        yield tmp
        write_manifest(tmp, kind=kind, command=command, scenario=scenario, started=started)
        try:
            _commit(tmp, out, overwrite, command)
        except RunDirError as exc:
            keep = True  # a complete run: say where it is
            raise RunDirError(f"{exc} (this run's files are kept in {tmp})") from None
    except BaseException:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def replacing(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Write one file through a temporary name in its directory and ``os.replace`` it in.

    Yields
    ------
    Path
        ``.NAME.partial-<pid>SUFFIX`` beside ``path`` (the suffix kept for writers that read
        it); removed if the block raises, else given a normal mode and renamed to ``path``.
    """
    from nonholo.results import _UMASK

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.partial-{os.getpid()}{path.suffix}"
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
