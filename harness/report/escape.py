"""Display text (names, class names, descriptions, notes) made safe for each output format:
one function per format, used by every table, template (the `latex` jinja2 filter) and
summary. The text is plain Unicode; the few symbols the tables print (±, ✗, ✓, †, ², −, –, ≥, ≤)
are written as such and each format spells them its own way."""

from __future__ import annotations

import html as _html
import re

# LaTeX: every character TeX treats as a command, group, parameter, comment or math shift
# becomes its printed form, so a name can never run a command (\input, \write18, ...).
_LATEX = {
    "\\": "\\textbackslash{}", "{": "\\{", "}": "\\}", "$": "\\$", "&": "\\&", "#": "\\#",
    "%": "\\%", "_": "\\_", "^": "\\^{}", "~": "\\~{}", "<": "\\textless{}",
    ">": "\\textgreater{}", "|": "\\textbar{}",
    "±": "$\\pm$", "✗": "\\xmark{}", "✓": "\\cmark{}", "†": "$^{\\dag}$", "²": "$^2$",
    "−": "$-$", "–": "--", "≥": "$\\geq$", "≤": "$\\leq$",
}  # fmt: skip
# Markdown (GitHub's tables): what starts emphasis, code, links or ends a cell; HTML is
# neutralised first, since Markdown passes tags through.
_MARKDOWN = re.compile(r"([\\`*_\[\]|~])")
_SPACE = re.compile(r"\s+")  # newlines and tabs end a table row or a LaTeX paragraph


def latex(text: str) -> str:
    """`text` as LaTeX that prints it; characters pdflatex has no glyph for print as '?'."""
    out = []
    for char in _SPACE.sub(" ", str(text)):
        if char in _LATEX:
            out.append(_LATEX[char])
        elif " " <= char <= "~":
            out.append(char)
        else:  # other Unicode (and control characters) would stop pdflatex
            out.append("?")
    return "".join(out)


def html(text: str) -> str:
    """`text` as HTML text (quotes included, for attributes), on one line."""
    return _html.escape(_SPACE.sub(" ", str(text)), quote=True)


def markdown(text: str) -> str:
    """`text` as one Markdown table cell or line: no tag, emphasis, link or cell break."""
    return _MARKDOWN.sub(r"\\\1", html(text))
