"""A griffe extension for the documentation site (mkdocs.yml): the docstrings are written
for readers of the source and for Sphinx-style tools, with reST roles (:class:`~a.B`,
:meth:`f`, :math:`x`) and ``.. math::`` blocks inside Google sections; mkdocstrings renders
Markdown, so this rewrites those constructs before it does.

- a role naming an object becomes an optional cross-reference (a link where the object is
  documented, its name in code where it is not): ``~`` shows the last component only;
- :math:`x` becomes inline math, a ``.. math::`` block display math (pymdownx.arithmatex).
"""

from __future__ import annotations

import re
import textwrap

import griffe

ROLE = re.compile(r":(?:class|meth|func|attr|mod|data|exc|obj|py:\w+):`(?P<target>[^`]+)`")
MATH_ROLE = re.compile(r":math:`(?P<tex>[^`]+)`")
MATH_BLOCK = re.compile(
    r"^(?P<indent>[ \t]*)\.\. math::[ \t]*\n(?P<body>(?:(?P=indent)[ \t]+.*\n|[ \t]*\n)+)", re.M
)


def _reference(obj: griffe.Object, target: str) -> str:
    """``~a.b.C`` → a link to ``a.b.C`` shown as ``C``; a name relative to the docstring's
    module (``TSK``, ``Paths.add``) is looked up among that module's members."""
    if "<" in target:  # "title <path>": the path, shown as the title
        title, path = target.split("<", 1)
        return _autoref(path.rstrip("> \n"), " ".join(title.split()))
    short = target.startswith("~")
    target = target.lstrip("~.").strip()
    call = target.endswith("()")
    target = target.removesuffix("()")
    shown = target.rsplit(".", 1)[-1] if short else target
    head = target.split(".", 1)[0]
    member = obj.module.members.get(head)
    if member is not None:
        base = member.target_path if member.is_alias else member.path
        target = base + target[len(head) :]
    return _autoref(target, shown + ("()" if call else ""))


def _autoref(identifier: str, title: str) -> str:
    return f'<autoref identifier="{identifier}" optional><code>{title}</code></autoref>'


def _math_block(match: re.Match) -> str:
    indent = match["indent"]
    body = textwrap.dedent(match["body"]).strip("\n")
    tex = "\n".join(indent + line for line in body.splitlines())
    return f"{indent}$$\n{tex}\n{indent}$$\n\n"


def convert(obj: griffe.Object, text: str) -> str:
    text = MATH_BLOCK.sub(_math_block, text + "\n").rstrip("\n")
    text = MATH_ROLE.sub(lambda m: f"${m['tex']}$", text)
    return ROLE.sub(lambda m: _reference(obj, m["target"]), text)


class ReSTRoles(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = convert(obj, obj.docstring.value)
