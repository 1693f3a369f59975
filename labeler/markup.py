"""Text from users and files, made safe for viser's markdown.

viser renders markdown with raw HTML enabled: a gauge type named
``<iframe srcdoc="<script>…">`` would run script in every tab that shows it, a
``<style>`` restyle the page and ``![x](http://…)`` make the browser fetch any URL.
Every string that a person or a file supplied (type names, units, inspection
points, places, authors, file names, error messages that quote them) goes
through :func:`md_text` before it is put in markdown; the app's own markup
(bold, tables) is written around it.  ``tests/test_markup.py`` walks hostile
strings through a CommonMark renderer with HTML on.
"""

from __future__ import annotations

import string

_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}
_PUNCTUATION = frozenset(string.punctuation) - set(_ENTITIES)


def md_text(value: object) -> str:
    """``value`` as literal text in markdown: HTML's special characters as entities,
    every other ASCII punctuation character backslash-escaped (CommonMark lets any of
    them be), line breaks and other control characters as spaces.  Not for use
    inside a code span, where escapes do not apply.

    >>> md_text("<b>2*3</b>")
    '&lt;b&gt;2\\\\*3&lt;/b&gt;'
    """
    out = []
    for ch in str(value):
        if ch in _ENTITIES:
            out.append(_ENTITIES[ch])
        elif ch in _PUNCTUATION:
            out.append("\\" + ch)
        elif ch < " " or ch == "\x7f":
            out.append(" ")
        else:
            out.append(ch)
    return "".join(out)
