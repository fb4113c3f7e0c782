"""A griffe extension (mkdocs.yml, mkdocstrings' ``extensions``): rh5opt's docstrings in
Markdown.

The docstrings are written for reading in the source and in ``help()``, with Sphinx roles
(``:func:`rh5opt.plan.solve```, ``:class:`~.window.CompiledWindow```) and the reST ``::``
before a literal block. Markdown shows a role's name and colons as text, so each role
becomes a code span of its target (a ``~`` drops all but the last name, as Sphinx does) and
a paragraph's closing ``::`` a single colon; the indented block after it is code in
Markdown already. Only the rendered copy changes: the source is left as it is.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?[a-z]+:`(~?)([^`<]+?)(?:\s*<([^`>]+)>)?`")
LITERAL = re.compile(r"(?<=\S)::$", re.MULTILINE)


def _role(match: re.Match) -> str:
    shorten, text, target = match.group(1), match.group(2).strip(), match.group(3)
    if target:  # :func:`title <target>`
        return f"`{text}`"
    if shorten:
        text = text.lstrip(".").rsplit(".", 1)[-1]
    return f"`{text.lstrip('.')}`"


def markdown_of(text: str) -> str:
    """``text`` (a docstring) with Sphinx roles as code spans and ``::`` as ``:``."""
    return LITERAL.sub(":", ROLE.sub(_role, text))


class RstToMarkdown(griffe.Extension):
    """Rewrites every loaded object's docstring with :func:`markdown_of`."""

    def on_object(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_of(obj.docstring.value)

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        # the package's own module is not passed to on_object
        if pkg.docstring is not None:
            pkg.docstring.value = markdown_of(pkg.docstring.value)
