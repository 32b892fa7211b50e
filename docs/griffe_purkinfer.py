"""Griffe extension for the API reference: the docstring conventions of purkinfer that
Google-style parsing does not know.

1. Cross-references are written as Sphinx roles (``:func:`~purkinfer.forward.Eikonal```,
   ``:class:`Heart```, ``:mod:`.base```). Each becomes a link to the object's reference entry,
   named as the role names it (``~`` keeps the last component). The name is resolved where the
   docstring stands (its imports and members, then its parents'); a target the reference does not
   render (a private helper, another project's object) is shown as code without a link.
2. Parameters that share a description are listed together (``lv_endocardium, rv_endocardium:``).
   Griffe's own check would report the group as one unknown name, so it is switched off in
   ``mkdocs.yml`` and done here name by name: a documented parameter the signature lacks is a
   warning (an error under ``mkdocs build --strict``).
3. Literal blocks are introduced the reStructuredText way, by a paragraph ending in ``::`` (or a
   line of ``::`` alone) above an indented block. The indented block is already a Markdown code
   block; the marker becomes ``:`` (or disappears), as Sphinx renders it.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|obj|exc|const):`(?P<body>[^`]+)`")
EXPLICIT = re.compile(r"^(?P<title>.*?)\s*<(?P<target>[^<>]+)>$")
LITERAL_ALONE = re.compile(r"^[ \t]*::[ \t]*\n", flags=re.MULTILINE)
LITERAL_END = re.compile(r"(?<=\S)::[ \t]*$", flags=re.MULTILINE)


def _resolve(obj: griffe.Object, name: str) -> str | None:
    """The full path ``name`` stands for in the scope of ``obj`` (None if it resolves nowhere)."""
    name = name.lstrip(".")
    root = obj.package.name
    if name == root or name.startswith(root + "."):
        return name
    head, _, rest = name.partition(".")
    scope = obj
    while scope is not None:
        try:
            path = scope.resolve(head)
        except (griffe.NameResolutionError, AttributeError, KeyError):
            scope = scope.parent
            continue
        return f"{path}.{rest}" if rest else path
    return None


def _link(obj: griffe.Object, match: re.Match) -> str:
    body = match.group("body").strip()
    explicit = EXPLICIT.match(body)
    if explicit:
        title, target = explicit.group("title"), explicit.group("target").lstrip("~!")
    else:
        target = body.lstrip("!")
        title = target.lstrip("~.").rsplit(".", 1)[-1] if target.startswith("~") else target.lstrip(".")
        target = target.lstrip("~")
    path = _resolve(obj, target)
    if path is None:
        return f"`{title}`"
    # 'optional': a target the reference does not render (a private helper) stays plain code
    return f'<autoref identifier="{path}" optional><code>{title}</code></autoref>'


def _documented_parameters(docstring: griffe.Docstring) -> list[tuple[str, int]]:
    """(name, line) of every parameter the docstring's Args sections name, groups split."""
    names = []
    for section in docstring.parse("google", warn_unknown_params=False, warn_missing_types=False):
        if section.kind is griffe.DocstringSectionKind.parameters:
            for param in section.value:
                for name in param.name.split(","):
                    names.append((name.strip().lstrip("*"), docstring.lineno or 0))
    return names


def _check_parameters(obj: griffe.Object) -> None:
    if not obj.is_function and not obj.is_class:
        return
    try:
        parameters = obj.parameters
    except (AttributeError, ValueError):
        return
    signature = {p.name for p in parameters}
    if any(p.kind is griffe.ParameterKind.var_keyword for p in parameters):
        return
    for name, line in _documented_parameters(obj.docstring):
        if name and name not in signature:
            griffe.logger.warning(
                f"{obj.relative_filepath}:{line}: Parameter '{name}' of {obj.path} does not appear in its signature"
            )


def _objects(obj: griffe.Object):
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _objects(member)


class PurkinferDocstrings(griffe.Extension):
    """Sphinx roles to links, the grouped-parameter check, literal-block markers (module docstring)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        for obj in _objects(pkg):
            if obj.docstring is None:
                continue
            _check_parameters(obj)
            text = ROLE.sub(lambda m, o=obj: _link(o, m), obj.docstring.value)
            obj.docstring.value = LITERAL_END.sub(":", LITERAL_ALONE.sub("", text))
