"""Render the docstrings' Sphinx roles (``:class:`~lmpcil.x.Y```, ``:func:``, ``:mod:``, ...)
as inline code in the documentation site (mkdocstrings does not read reST roles).

``:role:`~a.b.C``` becomes ```C``` (the tilde keeps the last component, as in Sphinx) and
``:role:`a.b.C``` becomes ```a.b.C```. Used by mkdocs.yml through mkdocstrings' ``extensions``.
"""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj|math):`(~?)([^`]+)`")


def _sub(match: re.Match) -> str:
    tilde, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if tilde else target}`"


class SphinxRoles(griffe.Extension):
    """Rewrite the roles of every loaded object's docstring."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:  # noqa: D102
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(_sub, obj.docstring.value)
