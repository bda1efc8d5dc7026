"""A griffe extension for the docs build: Sphinx roles in recede's docstrings become cross-references.

recede's docstrings write ``:class:`~recede.objectives.Objective``` and ``:meth:`Agent.act``` (reST roles).
Markdown would show them as literal text; this rewrites each one into an *optional* autoref: a link where the
target is rendered somewhere in the site, plain code where it is not (a private helper), so an unresolved role
never fails ``mkdocs build --strict``. Unqualified names are resolved in the scope of the object whose docstring
holds them (its class, then its module), as Sphinx does. Only the docs build loads this; src/ is unchanged.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|data|attr|mod|exc|obj):`(~?)([\w.]+)(?:\(\))?`")


def _resolve(obj: griffe.Object, name: str) -> str:
    """The full path of ``name`` as seen from ``obj``'s scope (``name`` itself when it is already qualified)."""
    if name.startswith("recede.") or name == "recede":
        return name
    head, _, rest = name.partition(".")
    scope: Any = obj if obj.is_class or obj.is_module else obj.parent
    while scope is not None:
        if scope.name == head and not rest:
            return scope.path
        if head in scope.members:
            member = scope.members[head]
            try:
                path = member.target_path if member.is_alias else member.path
            except Exception:  # an alias whose target griffe could not load: keep the scope's path
                path = member.path
            return f"{path}.{rest}" if rest else path
        scope = scope.parent
    return name


def _rewrite(obj: griffe.Object, text: str) -> str:
    def replace(match: re.Match[str]) -> str:
        tilde, name = match.group(1), match.group(2)
        title = name.rsplit(".", 1)[-1] if tilde else name
        return f'<autoref identifier="{_resolve(obj, name)}" optional><code>{title}</code></autoref>'

    return _ROLE.sub(replace, text)


def _walk(obj: griffe.Object, seen: set[str]) -> None:
    if obj.path in seen:
        return
    seen.add(obj.path)
    if obj.docstring is not None:
        obj.docstring.value = _rewrite(obj, obj.docstring.value)
    for member in obj.members.values():
        if not member.is_alias:
            _walk(member, seen)


class SphinxRoles(griffe.Extension):
    """Rewrite the reST roles of every docstring of a loaded package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        _walk(pkg, set())
