"""Every user- or file-supplied string reaches viser's markdown as text (issue 21.2).

The strings go through :func:`labeler.markup.md_text` and are rendered by a
CommonMark renderer with raw HTML on (as viser renders them, tables included): the
output must hold no tag, link or image of theirs, and its text must be theirs."""

from __future__ import annotations

import html
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs
from markdown_it import MarkdownIt

from labeler.markup import md_text

HOSTILE = [
    '<iframe srcdoc="<script>parent.x=1</script>">',
    "<script>alert(1)</script>",
    "<style>body{display:none}</style>",
    "![x](http://evil.example/leak.png)",
    "[click](javascript:alert(1))",
    "<img src=x onerror=alert(1)>",
    "**bold** _it_ `code` ~~s~~",
    "| a | b |\n|---|---|",
    "&lt;script&gt; &#60;b&#62;",
    '=HYPERLINK("http://e")',
    "line\nbreak\r\n# heading",
    "\\<b>\\",
    "<http://evil.example>",
    "name\x00\x07\x1b[31m",
]
MD = MarkdownIt("commonmark", {"html": True}).enable("table")


def _rendered_text(md: str) -> str:
    out = MD.render(md)
    body = re.sub(r"^<p>|</p>\n?$", "", out)
    assert "<" not in body.replace("&lt;", ""), out  # no tag of the string's own
    return html.unescape(body)


def _plain(s: str) -> str:
    """What the person should see: the string, control characters as spaces."""
    return "".join(" " if (c < " " or c == "\x7f") else c for c in s)


@pytest.mark.parametrize("s", HOSTILE)
def test_hostile_strings_render_as_their_own_text(s):
    assert _rendered_text(md_text(s)).strip() == _plain(s).strip()


@pytest.mark.parametrize("s", HOSTILE)
def test_hostile_strings_stay_text_inside_the_apps_own_markup(s):
    """In a table cell and in bold, as the review panel and live reading put them."""
    out = MD.render(f"| panel | reading |\n|---|---|\n| raw | {md_text(s)} |\n\n**{md_text(s)}**")
    assert "<script" not in out and "<iframe" not in out and "<img" not in out and "<style" not in out
    assert "<a " not in out and out.count("<tr>") == 2


@settings(max_examples=300, deadline=None)
@given(hs.text(alphabet=hs.characters(min_codepoint=1, max_codepoint=0x2FF), max_size=40))
def test_any_string_renders_as_itself(s):
    assert _rendered_text(md_text(s)).strip() == _plain(s).strip()
