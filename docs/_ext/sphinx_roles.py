"""A Griffe extension for the API reference: Sphinx roles become links, private parameters leave signatures.

The docstrings cross-reference with Sphinx's roles (``:class:`X```, ``:func:`~mod.f```...), which
mkdocstrings prints literally. Once the package is loaded, every role is rewritten into an
optional autorefs cross-reference: a link where its target is rendered in the reference, code
where it is not (torch, Gymnasium and SB3 names, private helpers), never a broken link. A target is
looked up as written, then from the docstring's own object outwards (its class, its module),
following imports to where the object is defined; ``~`` shows its last component, as in Sphinx.

Parameters whose names start with an underscore (SB3's ``_init_setup_model``) are internal
plumbing and are dropped from the rendered signatures.

Used from ``mkdocs.yml`` (``extensions: [docs/_ext/sphinx_roles.py]``); ``tests/test_docs.py``
checks the built page.
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|mod|data|exc|obj|const):`(?P<tilde>~?)(?P<target>[^`]+)`")


def _lookup(package: griffe.Module, path: str) -> griffe.Object | griffe.Alias | None:
    """The object at dotted ``path`` inside ``package`` (aliases followed), or ``None``."""
    if path == package.path:
        return package
    if not path.startswith(package.path + "."):
        return None
    try:
        found = package[path[len(package.path) + 1 :]]
    except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
        return None
    if found.is_alias:
        try:
            return found.final_target  # type: ignore[union-attr]
        except (griffe.AliasResolutionError, griffe.CyclicAliasError):
            return None
    return found


def resolve(package: griffe.Module, where: griffe.Object, target: str) -> str:
    """The canonical path of ``target`` as seen from ``where``'s docstring; ``target`` itself if not found."""
    target = target.strip().removesuffix("()")
    scope: griffe.Object | None = where
    candidates = [target]
    while scope is not None:
        candidates.append(f"{scope.path}.{target}")
        scope = scope.parent
    for candidate in candidates:
        found = _lookup(package, candidate)
        if found is not None:
            return found.path
    return target


def rewrite(text: str, package: griffe.Module, where: griffe.Object) -> str:
    """``text`` with every Sphinx role replaced by an optional autorefs cross-reference."""

    def replace(match: re.Match[str]) -> str:
        target = match["target"].strip()
        shown = target.rsplit(".", 1)[-1] if match["tilde"] else target
        identifier = resolve(package, where, target)
        return f'<autoref identifier="{html.escape(identifier)}" optional><code>{html.escape(shown)}</code></autoref>'

    return ROLE.sub(replace, text)


def _objects(obj: griffe.Object) -> Any:
    """``obj`` and every object defined under it (aliases skipped: they are rendered where they point)."""
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _objects(member)  # type: ignore[arg-type]


class SphinxRoles(griffe.Extension):
    """Rewrite the package's Sphinx roles and drop private parameters once it is loaded."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        """Walk the whole package (data is complete here, imports included)."""
        for obj in _objects(pkg):
            if obj.docstring is not None:
                obj.docstring.value = rewrite(obj.docstring.value, pkg, obj)
            if obj.is_function:
                function: griffe.Function = obj  # type: ignore[assignment]
                for parameter in [p for p in function.parameters if p.name.startswith("_")]:
                    del function.parameters[parameter.name]
