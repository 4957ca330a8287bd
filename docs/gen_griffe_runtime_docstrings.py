"""Griffe extension for the docs build: show the env classes' docstrings as they are at runtime.

``nmpc_gym.envs.docs.document_env`` appends tables generated from the plant record to an env class's
docstring when the class is defined; griffe reads docstrings from the source, so for the classes of the
modules in ``MODULES`` this extension imports the class and uses its runtime ``__doc__``.
"""

from __future__ import annotations

import importlib
import inspect
import sys
from pathlib import Path
from typing import Any

import griffe

MODULES = ("nmpc_gym.envs.",)
ROOT = str(Path(__file__).resolve().parents[1])
if sys.path[:1] != [ROOT]:
    sys.path.insert(0, ROOT)  # import this checkout, not another install of the package


class RuntimeDocstrings(griffe.Extension):
    def on_class_members(self, *, cls: griffe.Class, **kwargs: Any) -> None:
        if not cls.module.path.startswith(MODULES) or cls.docstring is None:
            return
        try:
            obj = getattr(importlib.import_module(cls.module.path), cls.name)
        except (ImportError, AttributeError):
            return
        runtime = inspect.cleandoc(obj.__doc__ or "")
        if runtime and runtime != cls.docstring.value:
            cls.docstring = griffe.Docstring(runtime, lineno=cls.docstring.lineno, parent=cls)
