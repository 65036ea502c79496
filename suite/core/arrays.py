"""The array namespace a problem's map computes with: ``xp = array_namespace(x)``, then ``xp.exp``, ``xp.stack``.

A map written this way runs unchanged on numpy arrays (the suite's numbers), on Taylor jets (the power series and
the linearization: suite.core.taylor) and on torch tensors (autograd, where a caller wants it), and importing it
costs no array library beyond numpy. The rule is the Python array API standard's: an array names its namespace by
``__array_namespace__`` (numpy >= 2 arrays and jets do); torch tensors do not yet, so they get
array_api_compat's torch namespace (``stack(..., axis=)`` as the standard spells it), imported only then.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np


def array_namespace(*arrays: object) -> ModuleType | object:
    """The namespace of the first argument that is not a numpy array or a number; numpy when all are."""
    for array in arrays:
        if isinstance(array, np.ndarray | np.generic | int | float):
            continue
        named = getattr(array, "__array_namespace__", None)
        if named is not None:
            return named()
        if type(array).__module__.startswith("torch"):
            import array_api_compat

            return array_api_compat.array_namespace(array)
        raise TypeError(
            f"array_namespace: {type(array).__name__} is not an array (numpy, a Taylor jet or a torch tensor)"
        )
    return np
