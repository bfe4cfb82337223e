"""A Griffe extension for the documentation site: Sphinx roles in docstrings as code.

quadblf's numpydoc docstrings name other objects with Sphinx roles
(``:func:`~quadblf.sim.single.simulate```, ``:class:`Status```), which
mkdocstrings would print as they are. This extension (``mkdocs.yml``:
``extensions: [tools/griffe_sphinx_roles.py]``) rewrites each to inline code
with the name a reader of Sphinx would see: the last part after ``~``, the
text before ``<target>``, else the whole target.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|exc|obj|const|ref):`([^`]+)`")


def shown(target: str) -> str:
    """The text Sphinx shows for a role's content."""
    m = re.fullmatch(r"\s*(.*?)\s*<[^>]+>\s*", target)
    if m:
        return m.group(1)
    if target.startswith("~"):
        return target[1:].rsplit(".", 1)[-1]
    return target.lstrip("!")


def rewrite(text: str) -> str:
    """``text`` with every Sphinx role replaced by inline code."""
    return ROLE.sub(lambda m: f"`{shown(m.group(1))}`", text)


class SphinxRolesAsCode(griffe.Extension):
    """Rewrite Sphinx roles in every docstring once the object tree is loaded."""

    def on_object(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = rewrite(obj.docstring.value)
