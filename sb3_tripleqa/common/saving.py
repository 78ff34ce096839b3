"""
Saving and loading :class:`sb3_tripleqa.TripleQA` models, in SB3's zip format.

- :func:`atomic_file`: a save replaces the target only once it is complete, so that a full disk or an
  interrupt during the save leaves the previous file intact (SB3 writes the zip in place).
- :func:`to_plain` / :func:`from_plain`: a plain-data (JSON) description of every field that SB3 cloudpickles
  (spaces, numpy arrays and generators, the policy class, the episode buffers). ``save`` writes it into the
  ``data`` JSON under :data:`PLAIN_DATA_KEY`, beside SB3's own entries, so that ``load(path, safe=True)`` can
  restore a model without unpickling anything. SB3's ordinary ``load`` ignores it.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import pathlib
import secrets
import stat
import warnings
import zipfile
from collections import deque
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

#: The key of the plain-data description in the ``data`` JSON of a save file.
PLAIN_DATA_KEY = "_plain_data"
#: The version of the description's format.
PLAIN_DATA_FORMAT = 1
#: The bit generators a description may name (numpy's own).
BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
_ARRAY_KINDS = "biuf"  # bool, integer, unsigned, float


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


def read_save_file(path: str | pathlib.Path | io.BufferedIOBase) -> bytes:
    """
    The bytes of a save file, read once (then parsed from memory: nothing can change between two reads).

    :param path: a path (``.zip`` is tried too, as SB3 does) or a readable file object
    :return: the file's content
    """
    if isinstance(path, (str, pathlib.Path)):
        candidate = pathlib.Path(path)
        if not candidate.exists() and pathlib.Path(f"{candidate}.zip").exists():
            candidate = pathlib.Path(f"{candidate}.zip")
        return candidate.read_bytes()
    return path.read()


def read_data_json(content: bytes, source: str) -> dict[str, Any]:
    """
    The ``data`` JSON of a save file, parsed without unpickling anything.

    :param content: the file's bytes
    :param source: the file's name, for the error messages
    :raises ValueError: for a file that is not a zip, is corrupt, or has no data
    """
    try:
        with zipfile.ZipFile(io.BytesIO(content)) as archive:
            if "data" not in archive.namelist():
                raise ValueError(f"{source} is not a complete TripleQA save file: No data found in the saved file")
            text = archive.read("data").decode()
    except zipfile.BadZipFile as error:
        raise ValueError(corrupt_zip_message(source, error) or f"Error: the file {source} wasn't a zip-file") from error
    data = json.loads(text)
    if not isinstance(data, dict):
        raise ValueError(f"{source}: the data of a save file is a JSON object, got {type(data).__name__}")
    return data


# ---------------------------------------------------------------------------------------------- plain data


def to_plain(value: Any, policy_aliases: Mapping[str, type]) -> Any:
    """
    A JSON-ready description of ``value``, from which :func:`from_plain` rebuilds it without unpickling.

    Described: JSON scalars; lists, tuples, dicts with string keys and deques of described values; numpy arrays
    and scalars of bool, integer or float dtype; numpy generators (their bit generator's state); ``Discrete``
    and ``MultiDiscrete`` spaces (with their generator); a policy class by its alias in ``policy_aliases``.

    :param value: the value
    :param policy_aliases: the algorithm's policy aliases
    :raises TypeError: for anything else
    """
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple, deque)):
        kind = "deque" if isinstance(value, deque) else type(value).__name__
        described = {"kind": kind, "items": [to_plain(item, policy_aliases) for item in value]}
        if isinstance(value, deque):
            described["maxlen"] = value.maxlen
        return described
    if isinstance(value, dict):
        if not all(isinstance(key, str) for key in value):
            raise TypeError("a dict with keys that are not strings")
        return {"kind": "dict", "items": {key: to_plain(item, policy_aliases) for key, item in value.items()}}
    if isinstance(value, np.ndarray) and value.dtype.kind in _ARRAY_KINDS:
        return {
            "kind": "ndarray",
            "dtype": value.dtype.name,
            "shape": list(value.shape),
            "data": value.ravel().tolist(),
        }
    if isinstance(value, np.generic) and value.dtype.kind in _ARRAY_KINDS:
        return {"kind": "scalar", "dtype": value.dtype.name, "value": value.item()}
    if isinstance(value, np.random.Generator):
        return {"kind": "generator", "state": to_plain(value.bit_generator.state, policy_aliases)}
    if type(value) in (spaces.Discrete, spaces.MultiDiscrete):
        rng = value._np_random  # noqa: SLF001 (the space's generator, None until used or seeded)
        described = {"kind": type(value).__name__, "dtype": value.dtype.name, "rng": to_plain(rng, policy_aliases)}
        if isinstance(value, spaces.Discrete):
            described.update(n=int(value.n), start=int(value.start))
        else:
            described.update(nvec=to_plain(value.nvec, policy_aliases), start=to_plain(value.start, policy_aliases))
        return described
    if isinstance(value, type):
        for alias, policy_class in policy_aliases.items():
            if value is policy_class:
                return {"kind": "policy", "name": alias}
    raise TypeError(f"no plain description of a {type(value).__name__}")


def from_plain(tree: Any, policy_aliases: Mapping[str, type]) -> Any:
    """
    The value that :func:`to_plain` described. Only the kinds it writes are rebuilt, from their plain fields.

    :param tree: the description (parsed JSON)
    :param policy_aliases: the algorithm's policy aliases
    :raises ValueError: for anything that is not such a description
    """
    if tree is None or isinstance(tree, (bool, int, float, str)):
        return tree
    if not isinstance(tree, dict) or not isinstance(tree.get("kind"), str):
        raise ValueError(f"not a plain description: {_short(tree)}")
    kind = tree["kind"]
    try:
        if kind in ("list", "tuple", "deque"):
            items = [from_plain(item, policy_aliases) for item in _field(tree, "items", list)]
            if kind == "deque":
                maxlen = tree.get("maxlen")
                if maxlen is not None and not (isinstance(maxlen, int) and maxlen >= 0):
                    raise ValueError(f"bad maxlen {maxlen!r}")
                return deque(items, maxlen=maxlen)
            return items if kind == "list" else tuple(items)
        if kind == "dict":
            return {str(key): from_plain(item, policy_aliases) for key, item in _field(tree, "items", dict).items()}
        if kind == "ndarray":
            dtype = _dtype(tree)
            shape = _field(tree, "shape", list)
            if not all(isinstance(n, int) and n >= 0 for n in shape):
                raise ValueError(f"bad shape {shape!r}")
            data = _field(tree, "data", list)
            if not all(isinstance(x, (bool, int, float)) for x in data):
                raise ValueError("array entries must be numbers")
            return np.array(data, dtype=dtype).reshape(shape)
        if kind == "scalar":
            value = tree.get("value")
            if not isinstance(value, (bool, int, float)):
                raise ValueError(f"bad scalar {value!r}")
            return _dtype(tree).type(value)
        if kind == "generator":
            state = from_plain(tree.get("state"), policy_aliases)
            name = state.get("bit_generator") if isinstance(state, dict) else None
            if name not in BIT_GENERATORS:
                raise ValueError(f"unknown bit generator {name!r} (known: {', '.join(BIT_GENERATORS)})")
            bit_generator = getattr(np.random, name)()
            bit_generator.state = state
            return np.random.Generator(bit_generator)
        if kind in ("Discrete", "MultiDiscrete"):
            dtype = _dtype(tree)
            if dtype.kind not in "iu":
                raise ValueError(f"a space of dtype {dtype}")
            if kind == "Discrete":
                space = spaces.Discrete(_field(tree, "n", int), start=_field(tree, "start", int), dtype=dtype)
            else:
                nvec, start = (from_plain(tree.get(name), policy_aliases) for name in ("nvec", "start"))
                space = spaces.MultiDiscrete(nvec, dtype=dtype, start=start)
            rng = from_plain(tree.get("rng"), policy_aliases)
            if rng is not None and not isinstance(rng, np.random.Generator):
                raise ValueError("a space's rng must be a generator")
            space._np_random = rng  # noqa: SLF001
            return space
        if kind == "policy":
            name = tree.get("name")
            if name not in policy_aliases:
                raise ValueError(f"unknown policy {name!r} (known: {', '.join(policy_aliases)})")
            return policy_aliases[name]
    except (TypeError, ValueError, OverflowError, KeyError) as error:
        raise ValueError(f"bad {kind} description ({error}): {_short(tree)}") from None
    raise ValueError(f"unknown kind {kind!r}: {_short(tree)}")


def _field(tree: dict[str, Any], name: str, kind: type) -> Any:
    value = tree.get(name)
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise ValueError(f"{name} must be a {kind.__name__}, got {_short(value)}")
    return value


def _dtype(tree: dict[str, Any]) -> np.dtype:
    name = tree.get("dtype")
    if not isinstance(name, str):
        raise ValueError(f"bad dtype {name!r}")
    dtype = np.dtype(name)
    if dtype.kind not in _ARRAY_KINDS or dtype.name != name:
        raise ValueError(f"bad dtype {name!r}")
    return dtype


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:77]}..."
