"""Argument checks shared across the package, so every module words its errors the same way."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "ArgumentTypeError",
    "check_finite_parameters",
    "check_saved_model",
    "discount",
    "entropy_coefficient",
    "finite_real",
    "integer",
    "layer_sizes",
    "non_negative",
    "non_negative_int",
    "positive",
    "positive_int",
    "probability",
    "real",
    "real_array",
    "seed",
    "subtask_index",
    "target_entropy",
]

# Each rule below is stated once, as "<name> must be <rule>, got <value>". A value of the wrong type
# raises ArgumentTypeError, one in the wrong range ValueError; both name the argument and the rule.


class ArgumentTypeError(TypeError, ValueError):
    """An argument of the wrong type (a ``str`` where a number belongs, a ``bool`` where an integer does).

    A ``TypeError``; also a ``ValueError``, because several of these checks raised ``ValueError`` for
    a wrong type before they were shared, and callers (the CLI among them) catch that, as
    ``numpy.exceptions.AxisError`` is both a ``ValueError`` and an ``IndexError``.
    """


#: The most env steps a run or a sweep's run may take: far past any training (a thousand years at
#: 30,000 steps/s), and below 2**53, so a step count stays exact through a float (``--scale``).
MAX_STEPS = 10**12
#: The most seeds a sweep may plan (each one is a run folder per method).
MAX_SEEDS = 10_000


def _wrong_type(value: Any, name: str, rule: str) -> ArgumentTypeError:
    return ArgumentTypeError(f"{name} must be {rule}, got {value!r} of type {type(value).__name__}")


def _out_of_range(value: Any, name: str, rule: str) -> ValueError:
    return ValueError(f"{name} must be {rule}, got {value!r}")


def _is_integer(value: Any) -> bool:
    # bool is an int subclass, but True is no count, seed or index.
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def boolean(value: Any, name: str) -> bool:
    """``value`` as a ``bool`` if it is one (Python or numpy), else ``ArgumentTypeError`` (no 0/1, no strings)."""
    if not isinstance(value, (bool, np.bool_)):
        raise _wrong_type(value, name, "a bool")
    return bool(value)


def integer(value: Any, name: str, *, rule: str = "an integer") -> int:
    """``value`` as an ``int`` if it is an integer (Python or numpy, not a bool), else ``ArgumentTypeError``."""
    if not _is_integer(value):
        raise _wrong_type(value, name, rule)
    return int(value)


def positive_int(
    value: Any, name: str, *, minimum: int = 1, maximum: int | None = None, allow_none: bool = False
) -> Any:
    """``value`` as an ``int`` if it is an integer (not a bool) ``>= minimum`` (and ``<= maximum``);
    ``None`` too with ``allow_none``.

    ``ArgumentTypeError`` for a non-integer, ``ValueError`` for one out of range, both naming ``name``.
    """
    if value is None and allow_none:
        return None
    rule = {0: "a non-negative integer", 1: "a positive integer"}.get(minimum, f"an integer >= {minimum}")
    rule += "" if maximum is None else f" of at most {maximum:,}"
    rule += " or None" if allow_none else ""
    number = integer(value, name, rule=rule)
    if number < minimum or (maximum is not None and number > maximum):
        raise _out_of_range(value, name, rule)
    return number


def non_negative_int(value: Any, name: str, *, allow_none: bool = False) -> Any:
    """``value`` as an ``int`` if it is an integer ``>= 0`` (``None`` too with ``allow_none``); see ``positive_int``."""
    return positive_int(value, name, minimum=0, allow_none=allow_none)


def seed(value: Any, name: str = "seed", *, allow_none: bool = False) -> Any:
    """A random seed: an integer in ``[0, 2**32)`` (numpy's seed range), or ``None`` with ``allow_none``."""
    if value is None and allow_none:
        return None
    rule = "an integer in [0, 2**32)" + (" or None" if allow_none else "")
    number = integer(value, name, rule=rule)
    if not 0 <= number < 2**32:
        raise _out_of_range(value, name, rule)
    return number


def subtask_index(value: Any, name: str, num_subtasks: int, *, names: bool = False) -> int:
    """``value`` as an ``int`` if it is an integer subtask index in ``[0, num_subtasks)``.

    ``names`` only words the rule for callers that also take a subtask's name (they look names up first).
    """
    rule = f"an integer subtask index in [0, {num_subtasks})"
    if names:
        rule = "a subtask name or " + rule
    index = integer(value, name, rule=rule)
    if not 0 <= index < num_subtasks:
        raise ValueError(f"{name} must be {rule}, got {value!r} (out of range)")
    return index


def layer_sizes(value: Any, name: str, *, allow_empty: bool = True) -> list[int]:
    """``value`` as a list of ``int`` if it is a list or tuple of positive integers (hidden layer widths).

    ``allow_empty=False`` refuses ``[]`` (a network with no hidden layer).
    """
    rule = f"a{'' if allow_empty else ' non-empty'} list of positive layer sizes"
    if not isinstance(value, (list, tuple)):
        raise _wrong_type(value, name, rule)
    if (not value and not allow_empty) or not all(_is_integer(size) and size > 0 for size in value):
        raise _out_of_range(value, name, rule)
    return [int(size) for size in value]


def real(value: Any, name: str, *, rule: str = "a number") -> float:
    """``value`` as a ``float`` if it is a real number (Python or numpy, not a bool), else ``ArgumentTypeError``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _wrong_type(value, name, rule)
    return float(value)


def real_array(value: Any) -> np.ndarray:
    """``value`` as a float64 array if it holds real numbers (integers or floats; not bools, strings,
    complex numbers or objects, which ``np.asarray(..., dtype=float)`` would turn into numbers); else
    ``TypeError`` (the caller names the argument and its rule)."""
    array = np.asarray(value)
    if array.dtype.kind not in "iuf":
        raise TypeError(f"not real numbers (dtype {array.dtype})")
    return array.astype(np.float64)


def finite_real(value: Any, name: str) -> float:
    """``value`` as a ``float`` if it is a finite real number (not a bool); the rule is named in the error."""
    rule = "a finite number"
    number = real(value, name, rule=rule)
    if not np.isfinite(number):
        raise _out_of_range(value, name, rule)
    return number


def non_negative(value: Any, name: str) -> float:
    """``value`` as a ``float`` if it is a finite real ``>= 0``; the rule is named in the error."""
    rule = "a finite number >= 0"
    number = real(value, name, rule=rule)
    if not (np.isfinite(number) and number >= 0):
        raise _out_of_range(value, name, rule)
    return number


def positive(value: Any, name: str) -> float:
    """``value`` as a ``float`` if it is a finite real ``> 0``; the rule is named in the error."""
    rule = "a finite number > 0"
    number = real(value, name, rule=rule)
    if not (np.isfinite(number) and number > 0):
        raise _out_of_range(value, name, rule)
    return number


def probability(value: Any, name: str, *, open_low: bool = False, open_high: bool = False) -> float:
    """``value`` as a ``float`` in ``[0, 1]``, without 0 with ``open_low``, without 1 with ``open_high``.

    The rule (the interval) is named in the error.
    """
    rule = f"a number in {'(' if open_low else '['}0, 1{')' if open_high else ']'}"
    number = real(value, name, rule=rule)
    above = number > 0.0 if open_low else number >= 0.0
    below = number < 1.0 if open_high else number <= 1.0
    if not (above and below):
        raise _out_of_range(value, name, rule)
    return number


def discount(value: Any, name: str = "gamma") -> float:
    """A discount factor: a ``float`` in the open interval ``(0, 1)``; the rule is named in the error."""
    return probability(value, name, open_low=True, open_high=True)


_ENT_COEF_RULE = "a finite number >= 0, 'auto' or 'auto_<init>' with a number <init> > 0"


def entropy_coefficient(value: Any, name: str = "ent_coef", *, allow_sequence: bool = False) -> Any:
    """Check SAC's entropy coefficient; return its initial value, a ``float`` (a tuple with ``allow_sequence``).

    ``"auto"`` starts at 1 and ``"auto_<init>"`` at ``init`` (both tuned); a number is fixed.
    ``ValueError`` naming ``name`` otherwise.
    """
    rule = _ENT_COEF_RULE + (", or one such number per subtask" if allow_sequence else "")
    if isinstance(value, str):
        head, sep, tail = value.partition("_")
        if head != "auto":
            raise ValueError(f"{name} must be {rule}, got {value!r}")
        if not sep:
            return 1.0
        try:
            init = float(tail)
        except ValueError:
            raise ValueError(f"{name} must be {rule}, got {value!r}") from None
        if not (np.isfinite(init) and init > 0):
            raise ValueError(f"{name} must be {rule}, got {value!r}")
        return init
    if allow_sequence and isinstance(value, (list, tuple, np.ndarray)):
        if len(value) == 0:
            raise ValueError(f"{name} must be {rule}, got {value!r}")
        return tuple(non_negative(v, f"{name}[{i}]") for i, v in enumerate(value))
    number = real(value, name, rule=rule)
    if not (np.isfinite(number) and number >= 0):
        raise _out_of_range(value, name, rule)
    return number


def target_entropy(value: Any, name: str = "target_entropy") -> Any:
    """``"auto"`` or a finite number (returned as ``float``); the rule is named in the error."""
    rule = "'auto' or a finite number"
    if isinstance(value, str):
        if value != "auto":
            raise _out_of_range(value, name, rule)
        return value
    number = real(value, name, rule=rule)
    if not np.isfinite(number):
        raise _out_of_range(value, name, rule)
    return number


def check_saved_model(path: Any, class_name: str, format_version: int | None = None) -> None:
    """Refuse a saved model file that is not a readable SB3 zip of ``class_name`` (``ValueError`` naming ``path``).

    robust-options models record their class in the zip's ``data`` (``robust_options_class``); a
    zip without that record was saved by another library (SB3's own ``SAC`` for instance) and is
    accepted only as ``SAC``. With ``format_version``, the file must record that version
    (``format_version`` in ``data``): the class's saved attributes are read as that format has them.
    """
    import io
    import json
    import os
    import zipfile

    if isinstance(path, io.IOBase):
        if not path.seekable():
            return  # a stream read once: SB3 reads it; nothing to peek at without consuming it
        shown = "the model stream"
        existing: Any = path
        start = path.tell()
    else:
        shown = os.fspath(path)
        candidates = [shown] if os.path.exists(shown) or shown.endswith(".zip") else [shown, shown + ".zip"]
        existing = next((p for p in candidates if os.path.isfile(p)), None)
        if existing is None:
            raise ValueError(f"path: no model file at {shown}")
    try:
        with zipfile.ZipFile(existing) as archive:
            names = set(archive.namelist())
            data = json.loads(archive.read("data")) if "data" in names else None
        if isinstance(path, io.IOBase):
            path.seek(start)  # where SB3 will read from
    except (zipfile.BadZipFile, OSError, ValueError) as error:
        raise ValueError(f"path: {shown} is not a model saved by Stable-Baselines3 (unreadable zip: {error})") from None
    if not isinstance(data, dict):
        raise ValueError(f"path: {shown} is not a model saved by Stable-Baselines3 (its zip has no 'data' object)")
    if "policy.pth" not in names:
        raise ValueError(f"path: {shown} holds no policy.pth (the network weights); the file is incomplete or damaged")
    saved = data.get("robust_options_class")
    if saved is None:  # saved before the record existed: a robust-options policy says which family, not which class
        policy_module = str((data.get("policy_class") or {}).get("__module__", ""))
        saved = class_name if policy_module.startswith("robust_options") and class_name != "SAC" else "SAC"
    if saved != class_name:
        raise ValueError(f"path: {shown} holds a {saved} model, not a {class_name} one; load it with {saved}.load")
    moved = _missing_modules(data)
    if moved:
        raise ValueError(
            f"path: {shown} was saved by an earlier release of robust-options: it names {', '.join(moved)}, which "
            "this release no longer has (the algorithms moved into per-algorithm packages); retrain the model, "
            "or load it with the release that saved it"
        )
    if format_version is not None and data.get("format_version") != format_version:
        found = data.get("format_version")
        found_text = "no format version (an earlier format)" if found is None else f"file format version {found!r}"
        raise ValueError(
            f"path: {shown} holds a {class_name} model with {found_text}, and this release of robust-options "
            f"reads format version {format_version} only; retrain the model, or load it with the robust-options "
            "release that saved it"
        )


def _missing_modules(data: dict[str, Any]) -> list[str]:
    """The robust_options modules that a saved model's pickled entries name and that do not exist (any more)."""
    import importlib.util

    named = {
        str(value["__module__"])
        for value in data.values()
        if isinstance(value, dict) and ":serialized:" in value and isinstance(value.get("__module__"), str)
    }
    missing = []
    for module in sorted(name for name in named if name == "robust_options" or name.startswith("robust_options.")):
        try:
            found = importlib.util.find_spec(module) is not None
        except ImportError:  # a parent package is gone too
            found = False
        if not found:
            missing.append(module)
    return missing


def check_finite_parameters(module: Any, path: Any) -> None:
    """``ValueError`` naming ``path`` and the tensors if a loaded model's weights hold NaN or inf."""
    import torch

    tensors = module.state_dict().items()
    broken = [name for name, tensor in tensors if tensor.is_floating_point() and not torch.isfinite(tensor).all()]
    if broken:
        shown = ", ".join(broken[:3]) + (", ..." if len(broken) > 3 else "")
        raise ValueError(f"path: the model in {path} has non-finite weights ({shown}): it diverged before it was saved")
