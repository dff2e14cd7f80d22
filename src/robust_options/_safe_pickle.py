"""Reading the pickles of a run folder without running code from them.

A checkpoint holds pickles: the state file (counters, generator states, the training envs with the
episode in progress), SB3's replay buffer file and the ``:serialized:`` entries of SB3's model zip.
``pickle.load`` calls whatever callable the file names, with whatever arguments it holds, so a
crafted file runs a shell command. :class:`RestrictedUnpickler` (Python's own pure-Python
unpickler with two opcodes narrowed, as the ``pickle`` docs' "Restricting Globals" suggests, and
as ``torch.load(weights_only=True)`` does) reads only:

- **names** (the ``GLOBAL`` opcodes): classes defined in the packages a run is built from
  (``robust_options``, ``gymnasium``, ``stable_baselines3``, ``numpy``, ``torch``, ``collections``,
  and the module of the run's own env), non-callable constants of those packages (``torch.float32``),
  and a fixed list of numpy, torch and builtin reconstruction functions. A function of any other
  name (``os.system``, ``builtins.eval``, ``subprocess.Popen`` through a dotted name) is refused.
- **calls** (``REDUCE``, ``INST``, ``OBJ``): only those reconstruction functions and containers,
  enums and named tuples. Other classes are only *created* (``NEWOBJ``: ``cls.__new__``, no
  ``__init__``) and filled (``BUILD``), which is how pickle protocol 2 and later stores every plain
  object, so a name that is allowed cannot be called with arguments the file chose (SB3's
  ``Monitor(env, filename=...)`` would open any file for writing).

What passes can still be large (memory) or wrong (a model of another run), never code.
"""

from __future__ import annotations

import collections
import enum
import io
import os
import pickle
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, Any

__all__ = ["UntrustedPickleError", "check_loads", "check_model_zip", "load", "loads"]

#: Packages whose classes a run folder's pickles may name.
TRUSTED_PACKAGES = ("robust_options", "gymnasium", "stable_baselines3", "numpy", "torch", "collections")

# Reconstruction functions that pickles of numpy arrays, numpy generators and torch tensors call.
_FUNCTIONS = (
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy.random._pickle", "__bit_generator_ctor"),
    ("numpy.random._pickle", "__generator_ctor"),
    ("numpy.random._pickle", "__randomstate_ctor"),
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
    ("torch._utils", "_rebuild_tensor_v2"),
    ("torch._utils", "_rebuild_parameter"),
)
_BUILTINS = ("set", "frozenset", "bytearray", "complex", "slice", "range", "bytes", "tuple", "list", "dict")


def _load_storage(data: bytes) -> Any:
    """``torch.storage._load_from_bytes`` as it should be: ``torch.load`` with ``weights_only=True``."""
    import torch

    return torch.load(io.BytesIO(data), weights_only=True)


# A pickled torch storage names torch.storage._load_from_bytes, which calls torch.load with
# weights_only=False: read through the safe form instead.
_SUBSTITUTES: dict[tuple[str, str], Callable[..., Any]] = {("torch.storage", "_load_from_bytes"): _load_storage}


class UntrustedPickleError(pickle.UnpicklingError):
    """A pickle names or calls something a run folder's files may not (see the module)."""


def _in_packages(module: str, packages: Iterable[str]) -> bool:
    return any(module == package or module.startswith(package + ".") for package in packages)


# The pure-Python unpickler, whose opcodes can be overridden one by one (the C one's cannot).
_PurePythonUnpickler: Any = pickle._Unpickler


class RestrictedUnpickler(_PurePythonUnpickler):
    """A pickle reader that resolves only trusted names and calls only reconstruction functions.

    Args:
        file: a binary file open for reading.
        packages: more packages (or modules) whose classes may be named: the module of a user's
            own env, say.
        source: what the file is, for error messages.
    """

    def __init__(self, file: IO[bytes], *, packages: Iterable[str] = (), source: str = "the pickle") -> None:
        super().__init__(file)
        self.packages = (*TRUSTED_PACKAGES, *packages)
        self.source = source
        self._callables: list[Any] = []

    def find_class(self, module: str, name: str) -> Any:
        """The object ``module.name`` if a run folder's pickle may name it (see the module)."""
        if (module, name) in _SUBSTITUTES:
            return _SUBSTITUTES[module, name]
        if "." in name:  # protocol 4's dotted names reach through attributes to other modules
            raise self._refuse(f"{module}.{name} (a dotted name)")
        if module == "builtins" and name in _BUILTINS:
            found = super().find_class(module, name)
            self._callables.append(found)
            return found
        if (module, name) in _FUNCTIONS:
            found = super().find_class(module, name)
            self._callables.append(found)
            return found
        if not _in_packages(module, self.packages):
            raise self._refuse(f"{module}.{name} (outside the packages a run is built from)")
        found = super().find_class(module, name)
        if isinstance(found, type):
            if not _in_packages(found.__module__, (*self.packages, "builtins")):
                raise self._refuse(f"{module}.{name} (defined in {found.__module__})")
            return found
        if callable(found):
            raise self._refuse(f"{module}.{name} (a function)")
        return found  # a constant: torch.float32, say

    def _may_call(self, function: Any) -> bool:
        if any(function is allowed for allowed in self._callables) or function in _SUBSTITUTES.values():
            return True
        if function in (collections.OrderedDict, collections.deque):
            return True
        if isinstance(function, type):
            import numpy as np
            import torch

            # Enums and named tuples rebuild from their values; dtypes and devices from their names.
            return issubclass(function, (enum.Enum, tuple)) or function in (np.dtype, torch.device)
        return False

    def _refuse(self, what: str) -> UntrustedPickleError:
        return UntrustedPickleError(
            f"{self.source} names {what}, which a run folder's files may not: only the packages a run is "
            f"built from ({', '.join(self.packages)}) and their data are read from it, never code"
        )

    def _checked_call(self, function: Any, args: tuple[Any, ...]) -> Any:
        if not self._may_call(function):
            name = getattr(function, "__qualname__", type(function).__name__)
            raise self._refuse(f"a call of {getattr(function, '__module__', '?')}.{name}")
        return function(*args)

    def load_reduce(self) -> None:
        """``REDUCE``: call the function below the arguments, if it may be called."""
        args = self.stack.pop()
        self.stack[-1] = self._checked_call(self.stack[-1], args)

    def _instantiate(self, klass: Any, args: list[Any]) -> None:
        """``INST`` and ``OBJ`` (protocols 0 and 1) call the class: only one that may be called."""
        self.append(self._checked_call(klass, tuple(args)))

    def load_newobj(self) -> None:
        """``NEWOBJ``: ``cls.__new__(cls, *args)`` for a class (no ``__init__``)."""
        args = self.stack.pop()
        cls = self.stack.pop()
        if not isinstance(cls, type):
            raise self._refuse(f"NEWOBJ of {cls!r}, not a class")
        self.append(cls.__new__(cls, *args))

    def load_newobj_ex(self) -> None:
        """``NEWOBJ_EX``: as ``NEWOBJ``, with keyword arguments."""
        kwargs = self.stack.pop()
        args = self.stack.pop()
        cls = self.stack.pop()
        if not isinstance(cls, type):
            raise self._refuse(f"NEWOBJ_EX of {cls!r}, not a class")
        self.append(cls.__new__(cls, *args, **kwargs))

    dispatch = dict(_PurePythonUnpickler.dispatch)
    dispatch[pickle.REDUCE[0]] = load_reduce
    dispatch[pickle.NEWOBJ[0]] = load_newobj
    dispatch[pickle.NEWOBJ_EX[0]] = load_newobj_ex


def loads(data: bytes, *, packages: Iterable[str] = (), source: str = "the pickle") -> Any:
    """The object pickled in ``data``, read with :class:`RestrictedUnpickler`."""
    return RestrictedUnpickler(io.BytesIO(data), packages=packages, source=source).load()


def load(path: str | os.PathLike[str], *, packages: Iterable[str] = ()) -> Any:
    """The object pickled in the file ``path``, read with :class:`RestrictedUnpickler`."""
    return loads(Path(path).read_bytes(), packages=packages, source=str(path))


def check_loads(data: bytes, *, packages: Iterable[str] = (), source: str = "the pickle") -> None:
    """Raise :class:`UntrustedPickleError` unless ``data`` reads with :class:`RestrictedUnpickler`.

    The standard unpickler, given the same bytes afterwards, then makes the same calls: only allowed ones.
    """
    loads(data, packages=packages, source=source)


def check_model_zip(data: bytes, *, packages: Iterable[str] = (), source: str = "the model") -> None:
    """Check every ``:serialized:`` entry of an SB3 model zip's ``data`` (cloudpickles) like :func:`check_loads`.

    SB3 loads the zip's tensors with ``torch.load(weights_only=True)`` already.
    """
    import base64
    import json
    import zipfile

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            if "data" not in archive.namelist():
                return  # SB3 refuses it itself
            entries = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, ValueError, KeyError) as error:
        raise UntrustedPickleError(f"{source} is not a readable model zip ({error})") from None
    if not isinstance(entries, dict):
        raise UntrustedPickleError(f"{source}'s data is not a JSON object")
    for key, entry in entries.items():
        if isinstance(entry, dict) and isinstance(entry.get(":serialized:"), str):
            check_loads(base64.b64decode(entry[":serialized:"]), packages=packages, source=f"{source} ({key})")
