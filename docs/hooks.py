"""MkDocs hook: the docstrings' Sphinx cross-reference roles as plain code in the API pages.

mfsim's docstrings write ``:class:`Scene``` and ``:func:`~mfsim.io.hdf5.open_run```; the
Python handler renders the role name as text before the code span. This drops the role name
and a leading ``~`` so the page shows the name alone.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj):(<code>)~?")


def on_page_content(html: str, **kwargs) -> str:
    return _ROLE.sub(r"\1", html)
