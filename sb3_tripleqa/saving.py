"""
Saving and loading :class:`sb3_tripleqa.TripleQA` models, in SB3's zip format.

- :func:`atomic_file`: a save replaces the target only once it is complete, so that a full disk or an
  interrupt during the save leaves the previous file intact (SB3 writes the zip in place).
"""

from __future__ import annotations

import contextlib
import io
import os
import pathlib
import secrets
import stat
import warnings
import zipfile
from collections.abc import Iterator

# ---------------------------------------------------------------------------------------------- writing files


def save_target(path: str | pathlib.Path) -> pathlib.Path:
    """
    The file that SB3's ``save`` writes for ``path``: ``.zip`` added to a name without a suffix, ``_2`` added to
    the name of a folder (with SB3's warning), missing parent folders created (also with its warning).

    :param path: the path given to ``save``
    :return: the file to write
    """
    target = pathlib.Path(path)
    if target.suffix == "":
        target = target.with_name(f"{target.name}.zip")
    while target.is_dir():
        warnings.warn(f"Path '{target}' is a folder. Will save instead to {target}_2", stacklevel=3)
        target = target.with_name(f"{target.name}_2")
    if not target.parent.exists():
        warnings.warn(f"Path '{target.parent}' does not exist. Will create it.", stacklevel=3)
        target.parent.mkdir(parents=True, exist_ok=True)
    return target


@contextlib.contextmanager
def atomic_file(target: pathlib.Path) -> Iterator[io.BufferedWriter]:
    """
    A binary file that replaces ``target`` (``os.replace``) when the block completes.

    The data goes to a temporary file in the target's folder, is flushed to the disk, and then takes the
    target's name; an existing target keeps its permission bits, a symbolic link its link (the file it points
    to is replaced). On any failure, an interrupt included, the target is untouched and the temporary file
    removed.

    :param target: the file to write
    :raises OSError: when the temporary file cannot be created (naming the target)
    """
    target = pathlib.Path(os.path.realpath(target))
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        temporary = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
        try:
            fd = os.open(temporary, flags, 0o666)
            break
        except FileExistsError:
            continue
        except OSError as error:
            raise OSError(error.errno, f"Cannot save the model: {error.strerror}", str(target)) from error
    else:
        raise FileExistsError(f"Cannot save to {target}: no free temporary name in its folder")
    try:
        with open(fd, "wb") as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        with contextlib.suppress(FileNotFoundError):
            os.chmod(temporary, stat.S_IMODE(os.stat(target).st_mode))
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    with contextlib.suppress(OSError):  # make the new name durable too (POSIX)
        directory = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(directory)
        finally:
            os.close(directory)


# ---------------------------------------------------------------------------------------------- reading files


def corrupt_zip_message(source: str, error: BaseException) -> str | None:
    """
    The message for a zip member whose CRC does not match (``zipfile.BadZipFile("Bad CRC-32 ...")``), which SB3
    reports as "wasn't a zip-file"; ``None`` for any other error.
    """
    if isinstance(error, zipfile.BadZipFile) and "CRC" in str(error):
        return f"{source} is corrupt: {error} (a CRC mismatch: the file changed after it was written)"
    return None
