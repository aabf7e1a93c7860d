"""A module imported on its first attribute read.

The API imports the science modules for their types, names and method specs, but only
the worker and a few routes run them: binding a heavy library (SciPy, OpenCV, Plotly,
Arrow) with :func:`lazy_module` keeps it out of the API's memory until a request
calls into it. Each binding site imports the real module under ``TYPE_CHECKING`` so
mypy sees the library's types.

The standard library's :class:`importlib.util.LazyLoader` was not used: it puts a
placeholder in ``sys.modules`` at once (so ``sys.modules`` no longer tells what is loaded,
which ``tests/service/test_api_imports.py`` reads to hold the API's memory goal) and its
``find_spec`` of ``scipy.signal`` already imports ``scipy``. This proxy touches
``sys.modules`` only when the library really is imported.
"""
from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any


class _LazyModule:
    """Stands for the module ``name``; imports it when an attribute is first read and
    keeps each attribute read (functions, classes, constants) for the next reads."""

    def __init__(self, name: str) -> None:
        self._lazy_name = name

    def __getattr__(self, attribute: str) -> Any:
        module = importlib.import_module(self._lazy_name)
        value = getattr(module, attribute)
        setattr(self, attribute, value)
        return value

    def __repr__(self) -> str:
        return f"<lazy module {self._lazy_name!r}>"


def lazy_module(name: str) -> ModuleType:
    """``name`` as a module object that is imported on its first attribute read."""
    proxy: Any = _LazyModule(name)
    return proxy  # typed as the module: callers bind the real one under TYPE_CHECKING
