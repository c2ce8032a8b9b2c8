"""Compiled forms of components: marking, lazy compilation and the on-disk cache.

A component's compiled form is a module-level function marked with :func:`kernel`, written in
the subset of Python that numba compiles. It stays a plain Python function until the first
compiled run asks for it (:func:`ensure_compiled`), so that ``import nonholo`` does not import
numba. Then every marked function of every module that holds one becomes a numba dispatcher
with ``cache=True``, and the module globals that name a marked function (in any module that
imported it) are rebound to the dispatcher, so that a kernel calling another kernel finds the
compiled one.

The cache. Every compiled artefact lives under one directory, :func:`cache_dir`:
``$NONHOLO_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/nonholo`` (``~/.cache/nonholo``). Under
it, numba's cache (unless ``NUMBA_CACHE_DIR`` is already set, which then wins) is in
``numba-<key>``, where the key hashes nonholo's own source files and numba's version: numba
checks only a cached function's own file, so a changed callee in another file would otherwise
load a stale compiled caller. Generated loops are in ``generated/``, named by the hash of their
source (:mod:`nonholo.kernels.compose`). Removing the directory is a cold start.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import gc
import hashlib
import importlib.util
import os
import sys
import threading
import types
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

__all__ = ["cache_dir", "ensure_compiled", "kernel", "numba_available"]

#: ``(module name, function name)`` of every marked function, in marking order.
_MARKED: list[tuple[str, str]] = []
#: What each marked function becomes: ``{module name: {function name: options}}``.
_OPTIONS: dict[str, dict[str, dict[str, Any]]] = {}
#: Plain function -> dispatcher, once compiled.
_DISPATCHERS: dict[Callable[..., Any], Any] = {}
_NUMBA: Any = None
#: How many marks the last compilation saw (a new mark, e.g. a user's kernel, triggers another).
_SEEN = 0


def kernel(fn: Callable[..., Any] | None = None, **options: Any) -> Any:
    """Mark a module-level function as (part of) a component's compiled form.

    Parameters
    ----------
    fn : callable
        The function; ``@kernel`` or ``@kernel(inline="always")``.
    **options
        Extra ``numba.njit`` options. Always set: ``cache=True``, ``error_model="numpy"``
        (a division by zero gives inf/nan, which the simulator reports, instead of raising in
        a thread) and ``fastmath=False`` (a robot's result must not depend on its SIMD lane,
        hence on the batch size or the thread count).
    """

    def mark(f: Callable[..., Any]) -> Callable[..., Any]:
        _MARKED.append((f.__module__, f.__name__))
        _OPTIONS.setdefault(f.__module__, {})[f.__name__] = options
        if _NUMBA is not None:  # marked after the first compilation: compile it now
            _compile_new(f)
            return _DISPATCHERS.get(f, f)
        return f

    return mark if fn is None else mark(fn)


def cache_dir() -> Path:
    """The directory that holds every compiled artefact of nonholo (module docstring)."""
    env = os.environ.get("NONHOLO_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nonholo"


@functools.cache
def _source_key() -> str:
    """Hash of nonholo's source files and numba's version (the numba cache's directory key).

    Computed before numba is imported (its cache directory must be set first), and cheaply:
    numba's version comes from its ``_version.py`` (version and revision), found without
    importing numba or reading package metadata (``importlib.metadata`` scans every installed
    distribution, a noticeable part of a warm first run).
    """
    return source_hash(Path(__file__).resolve().parents[1], _numba_stamp())


def _numba_stamp() -> bytes:
    """What identifies the installed numba: its ``_version.py``, else its location and times."""
    try:
        spec = importlib.util.find_spec("numba")
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.submodule_search_locations:
        return b"no numba"
    folder = Path(next(iter(spec.submodule_search_locations)))
    try:
        return (folder / "_version.py").read_bytes()
    except OSError:  # a source checkout: its version is computed at import; use the files' times
        init = folder / "__init__.py"
        try:
            st = init.stat()
        except OSError:
            return str(folder).encode()
        return f"{init}:{st.st_mtime_ns}:{st.st_size}".encode()


def source_hash(root: Path, salt: bytes = b"") -> str:
    """Hash of every ``*.py`` under ``root`` (relative names and contents), Python and ``salt``.

    Parameters
    ----------
    root : Path
        The package directory (nonholo's own, for :func:`_source_key`).
    salt : bytes
        What else the key depends on (numba's version stamp).

    Returns
    -------
    str
        16 hex digits; any changed, added, removed or renamed source file changes it.
    """
    h = hashlib.sha256(salt)
    h.update(sys.version.encode())
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(len(data := path.read_bytes()).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()[:16]


def numba_available() -> bool:
    """Whether numba can be imported (it is a core dependency; a broken install says no)."""
    try:
        _import_numba()
    except ImportError:
        return False
    return True


def _import_numba() -> Any:
    global _NUMBA
    if _NUMBA is None:
        if "numba" not in sys.modules and not os.environ.get("NUMBA_CACHE_DIR"):
            path = cache_dir() / f"numba-{_source_key()}"
            try:
                path.mkdir(parents=True, exist_ok=True)
                os.environ["NUMBA_CACHE_DIR"] = str(path)
            except OSError:  # unwritable: numba then caches beside the sources, or not at all
                pass
        import numba

        _NUMBA = numba
        atexit.register(_exit_lightly)
        _inline_without_copies()
    return _NUMBA


_FRESH = threading.local()


class _CopyForFreshIR:
    """``copy`` as numba's ``inline_ir`` sees it: no copy of a callee IR built for one call.

    ``InlineWorker.inline_function`` (how ``inline="always"`` is done) builds the callee's IR
    anew for each call site, hands it to ``inline_ir`` and drops it; ``inline_ir`` still
    deep-copies it block by block, twice, each block with its own copy of the callee's whole
    scope (numba#8989; numba-cuda#689 and numba-cuda-mlir#197 skip these copies for such
    fresh IR). Profiled, those copies were about a third of compiling robust_circle's loop.
    Only ``inline_ir``'s ``copy_ir``, called from ``inline_function``, skips them; every
    other deep copy is ``copy.deepcopy``.
    """

    def __init__(self, copy_module: types.ModuleType, copy_ir: types.CodeType) -> None:
        self._copy = copy_module
        self._copy_ir = copy_ir

    def deepcopy(self, x: Any, memo: Any = None) -> Any:
        if getattr(_FRESH, "on", False) and sys._getframe(1).f_code is self._copy_ir:
            return x
        return self._copy.deepcopy(x, memo)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._copy, name)


@contextlib.contextmanager
def _fresh() -> Iterator[None]:
    before = getattr(_FRESH, "on", False)
    _FRESH.on = True
    try:
        yield
    finally:
        _FRESH.on = before


def _inline_without_copies() -> None:
    """Let numba inline a callee's fresh IR without copying it (:class:`_CopyForFreshIR`).

    Applied only when numba's inliner has the shape this was written against (numba 0.68:
    ``InlineWorker.inline_function`` calling ``run_untyped_passes`` then ``inline_ir``, whose
    nested ``copy_ir`` deep-copies through the module's ``copy``); else numba is left as it
    is. ``NONHOLO_NUMBA_INLINE_COPY=1`` leaves it too.
    """
    if os.environ.get("NONHOLO_NUMBA_INLINE_COPY") == "1":
        return
    try:
        from numba.core import inline_closurecall as icc
    except ImportError:
        return
    worker = getattr(icc, "InlineWorker", None)
    inline_ir = getattr(worker, "inline_ir", None)
    run_untyped = getattr(worker, "run_untyped_passes", None)
    inline_function = getattr(worker, "inline_function", None)
    if (
        inline_ir is None
        or run_untyped is None
        or inline_function is None
        or getattr(inline_function, "_nonholo", False)
        or not isinstance(getattr(icc, "copy", None), types.ModuleType)
        or inline_function.__code__.co_names[:1] != ("run_untyped_passes",)
    ):
        return
    nested = [
        c
        for c in inline_ir.__code__.co_consts
        if isinstance(c, types.CodeType) and c.co_name == "copy_ir" and "deepcopy" in c.co_names
    ]
    if len(nested) != 1:
        return

    def fresh_inline_function(
        self: Any, caller_ir: Any, block: Any, i: int, function: Any, arg_typs: Any = None
    ) -> Any:
        callee_ir = self.run_untyped_passes(function)  # this call's own IR, dropped after
        freevars = function.__code__.co_freevars
        with _fresh():
            return self.inline_ir(caller_ir, block, i, callee_ir, freevars, arg_typs=arg_typs)

    fresh_inline_function._nonholo = True  # type: ignore[attr-defined]
    fresh_inline_function.__doc__ = inline_function.__doc__
    icc.copy = _CopyForFreshIR(icc.copy, nested[0])
    worker.inline_function = fresh_inline_function


def _exit_lightly() -> None:
    """At exit: collect the garbage once, then freeze what is left (``gc.freeze``).

    With numba loaded (its typing and lowering registries, the code library) the interpreter's
    shutdown spent about 0.25 s in its garbage collections over objects that live until the
    end anyway, a quarter of a warm first run. The collection here still finalizes every
    object that is garbage at exit (as the shutdown's first collection would); the shutdown's
    later collections then skip the frozen survivors, which the process's end frees.
    ``NONHOLO_EXIT_GC=full`` keeps Python's own shutdown.
    """
    if os.environ.get("NONHOLO_EXIT_GC") == "full":
        return
    gc.collect()
    gc.freeze()


def _compile_new(marking: Callable[..., Any] | None = None) -> None:
    """Make a dispatcher of every marked function that has none yet.

    ``marking`` is a function being marked while its module is still being imported (after the
    first compilation): it is not yet a global of its module, so it is passed as is.
    """
    global _SEEN
    if _SEEN == len(_MARKED):
        return
    _SEEN = len(_MARKED)
    numba = _NUMBA
    for module_name, names in _OPTIONS.items():
        module = sys.modules[module_name]
        for name, options in names.items():
            plain = getattr(module, name, None)
            if plain is None and marking is not None and marking.__module__ == module_name:
                plain = marking if marking.__name__ == name else None
            if plain is None or plain in _DISPATCHERS.values():
                continue
            if plain not in _DISPATCHERS:
                jit = {"error_model": "numpy", "fastmath": False, "inline": "always", **options}
                try:
                    _DISPATCHERS[plain] = numba.njit(cache=True, **jit)(plain)
                except RuntimeError:  # no writable cache directory: compile in every process
                    _DISPATCHERS[plain] = numba.njit(cache=False, **jit)(plain)
    # rebind every global that names a marked plain function, wherever it was imported
    for module in list(sys.modules.values()):
        name = getattr(module, "__name__", "")
        if not (name == "nonholo" or name.startswith("nonholo.") or name in _OPTIONS):
            continue
        for attr, value in list(vars(module).items()):
            if callable(value) and value in _DISPATCHERS:
                setattr(module, attr, _DISPATCHERS[value])


def ensure_compiled() -> Any:
    """Import numba and turn every marked function into its dispatcher; returns numba.

    Raises
    ------
    ImportError
        If numba cannot be imported.
    """
    numba = _import_numba()
    _compile_new()
    return numba


def dispatcher(fn: Callable[..., Any]) -> Any:
    """The compiled form of a marked function (after :func:`ensure_compiled`)."""
    return _DISPATCHERS.get(fn, fn)
