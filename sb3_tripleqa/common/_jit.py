"""The one numba decorator of the package's hot compiled code."""

from __future__ import annotations

import numba

#: ``numba.njit`` for the functions on the hot path (the update rule, the world's dynamics, the
#: compiled loop), with
#:
#: - ``cache=True``: compiled code is cached on disk, so a second process does not compile again;
#: - ``error_model="numpy"``: a float division by zero gives inf/nan instead of raising, which keeps
#:   exception handling off the hot path (a guarded division otherwise costs about 35 ns);
#: - ``_nrt=False``: no reference counting of arrays. With it, every call of a function that may call
#:   another one with array arguments increfs and decrefs each array (about 100 ns a step here).
#:   These functions therefore never allocate: callers pass every array, scratch space included. They
#:   also take only arrays and numbers: numba unboxes some objects (a ``np.random.Generator``) by taking a
#:   reference that only reference counting releases, and by running Python code that a Ctrl-C can make
#:   fail unchecked. Random generators are passed as their states instead (:mod:`sb3_tripleqa.common._pcg64`).
jit = numba.njit(cache=True, error_model="numpy", _nrt=False, inline="always")
