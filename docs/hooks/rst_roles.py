"""Griffe extension for the API reference: hapticd's docstrings cross-reference in
reStructuredText's roles (``:class:`Log```, ``:func:`~hapticd.x.y```), which Markdown
would show as written; here they become code spans."""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|mod|data|exc|obj|const):`~?([^`]+)`")


class RstRoles(griffe.Extension):
    def on_object(self, *, obj: Any, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(r"`\1`", obj.docstring.value)
