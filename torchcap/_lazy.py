"""Lazy attributes of a package (PEP 562): import a submodule on first use of a name.

Example:
    >>> getattr_ = lazy_getattr("demo", {"sqrt": "math"})
    >>> getattr_("sqrt")(4.0)
    2.0
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_getattr(package: str, names: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that imports ``names[name]`` and returns its ``name``.

    A value naming the module itself (``names["solve"] == "torchcap.solve"``
    with ``name`` its last part) returns the module.

    Args:
        package: The package's ``__name__``, for the error message.
        names: Attribute name to the module that defines it.

    Returns:
        The ``__getattr__`` function.
    """

    def __getattr__(name: str) -> Any:
        target = names.get(name)
        if target is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module = importlib.import_module(target)
        if target.rsplit(".", 1)[-1] == name:
            return module
        return getattr(module, name)

    return __getattr__
