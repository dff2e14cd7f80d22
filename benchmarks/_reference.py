"""What every differential check against the authors' code (keyshor/rosac) needs first: one of their files imported."""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path


def load_module(name: str, path: Path) -> types.ModuleType:
    """Import the file ``path`` as module ``name``, entered in ``sys.modules`` before it runs (their modules
    import each other by name)."""
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
