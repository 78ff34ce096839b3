"""
The one numba decorator of the package's hot compiled code, and the disk cache that every compiled function of the
package reads through.

numba writes its cache files (an index ``<function>-<line>.pyXY.nbi`` and one data file ``….N.nbc`` per
specialization) by rename, but without ``fsync``, and never checks them when it loads them: a file cut short by a
crash, a full disk or a copy fails to unpickle, and numba raises from every call of the function until the file is
deleted by hand. The package's functions therefore cache through :class:`RecoveringCache`, which turns each
failure of the disk cache into a :class:`DiskCacheWarning` and a compilation:

- a file that fails to load: the function's index and data files are removed (the warning names them), and the
  function is compiled again, once, and saved afresh;
- the same function failing to load again, files that cannot be removed, or a save that fails (a full disk, a
  directory made read-only): the disk cache is turned off for the rest of the process (as ``cache=False``) and the
  functions are compiled in memory;
- no writable cache directory at all (``NUMBA_CACHE_DIR``, the package's ``__pycache__`` and the user's cache
  directory; numba picks the first it can write to): the functions are compiled without a disk cache.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
from numba.core.caching import FunctionCache


class DiskCacheWarning(RuntimeWarning):
    """numba's disk cache failed (a damaged file, a full disk, no writable directory): the code is compiled again."""


#: Whether the package's functions use numba's disk cache in this process (turned off by :func:`disable_disk_cache`).
_disk_cache_on = True
#: The index files whose function failed to load and was compiled again in this process (a second failure of one
#: turns the disk cache off).
_recovered: set[str] = set()


def disk_cache_enabled() -> bool:
    """Whether the package's compiled functions load from and save to numba's disk cache in this process."""
    return _disk_cache_on


def disable_disk_cache(reason: str) -> None:
    """
    Turn numba's disk cache off for the package's functions for the rest of the process (as ``cache=False``):
    they compile in memory. Warns once, with ``reason``.

    :param reason: what failed, for the warning
    """
    global _disk_cache_on
    if _disk_cache_on:
        _disk_cache_on = False
        warnings.warn(
            f"{reason}; numba's disk cache is off for this process (its code is compiled in memory, again in each "
            "process). Set NUMBA_CACHE_DIR to a writable directory to keep compiled code between runs.",
            DiskCacheWarning,
            stacklevel=3,
        )


class RecoveringCache(FunctionCache):
    """
    numba's disk cache of one function (:class:`numba.core.caching.FunctionCache`), which recovers from damaged files
    and failed writes instead of raising (see the module's docstring).

    :param py_func: the jitted Python function
    """

    def cache_files(self) -> list[Path]:
        """This function's files in the cache directory: its index and its data files (one per specialization)."""
        cache_file = self._cache_file
        index = Path(cache_file._index_path)  # noqa: SLF001 (numba's file names are its own)
        data = cache_file._data_name_pattern.replace("{number:d}", "*")  # noqa: SLF001
        return [index, *sorted(index.parent.glob(data))]

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        """numba's load of one specialization; ``None`` (compile it) when the disk cache is off or its files fail."""
        if not _disk_cache_on:
            return None
        try:
            return super().load_overload(sig, target_context)
        except Exception as error:  # any failure of numba's unpickling and rebuilding of a damaged file
            index = self._cache_file._index_path  # noqa: SLF001
            what = (
                f"numba's disk cache of {self._py_func.__qualname__} failed to load ({type(error).__name__}: {error})"
            )
            if index in _recovered:
                disable_disk_cache(f"{what} in {self._cache_path}, again after its files were removed")
                return None
            removed, kept = [], []
            for path in self.cache_files():
                try:
                    path.unlink()
                    removed.append(path.name)
                except FileNotFoundError:  # removed by another process meanwhile, or an index never written
                    pass
                except OSError as unlink_error:
                    kept.append(f"{path.name} ({unlink_error.strerror})")
            _recovered.add(index)
            if kept:
                disable_disk_cache(f"{what}, and its files in {self._cache_path} cannot be removed: {', '.join(kept)}")
                return None
            warnings.warn(
                f"{what}: removed {', '.join(removed)} from {self._cache_path}; compiling it again",
                DiskCacheWarning,
                stacklevel=2,
            )
            return None

    def save_overload(self, sig: Any, data: Any) -> None:
        """numba's save of one specialization; a failure (a full disk, a read-only directory) turns the cache off."""
        if not _disk_cache_on:
            return
        try:
            super().save_overload(sig, data)
        except Exception as error:
            disable_disk_cache(
                f"numba could not save {self._py_func.__qualname__} to its disk cache in {self._cache_path} "
                f"({type(error).__name__}: {error})"
            )


def njit_cached(**options: Any) -> Callable[[Callable], Any]:
    """
    ``numba.njit(cache=True, **options)`` with the disk cache of :class:`RecoveringCache`: the decorator of every
    function of the package that numba caches on disk.

    :param options: numba's options (not ``cache``)
    :return: the decorator
    """

    def decorate(function: Callable) -> Any:
        dispatcher = numba.njit(**options)(function)
        if not hasattr(dispatcher, "py_func") or not _disk_cache_on:  # NUMBA_DISABLE_JIT gives the function
            return dispatcher
        try:
            dispatcher._cache = RecoveringCache(dispatcher.py_func)  # noqa: SLF001 (what enable_caching() sets)
        except RuntimeError as error:  # numba found no cache directory it can write to
            disable_disk_cache(str(error))
        return dispatcher

    return decorate


#: ``numba.njit`` for the functions on the hot path (the update rule, the world's dynamics, the
#: compiled loop), with
#:
#: - ``cache=True`` (:func:`njit_cached`): compiled code is cached on disk, so a second process does not compile
#:   again; a damaged cache file is removed and compiled again, with a :class:`DiskCacheWarning`;
#: - ``error_model="numpy"``: a float division by zero gives inf/nan instead of raising, which keeps
#:   exception handling off the hot path (a guarded division otherwise costs about 35 ns);
#: - ``_nrt=False``: no reference counting of arrays. With it, every call of a function that may call
#:   another one with array arguments increfs and decrefs each array (about 100 ns a step here).
#:   These functions therefore never allocate: callers pass every array, scratch space included. They
#:   also take only arrays and numbers: numba unboxes some objects (a ``np.random.Generator``) by taking a
#:   reference that only reference counting releases, and by running Python code that a Ctrl-C can make
#:   fail unchecked. Random generators are passed as their states instead (:mod:`sb3_tripleqa.common._pcg64`).
jit = njit_cached(error_model="numpy", _nrt=False, inline="always")
