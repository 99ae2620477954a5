"""Sections of docs/results.md owned by one benchmark script each, between marker comments.

``replace_section(path, name, text)`` rewrites only the part between ``<!-- begin NAME -->`` and
``<!-- end NAME -->`` (appending it when absent); ``kept_sections(path)`` returns every such part so
that a script regenerating the whole file keeps the others.
"""

from __future__ import annotations

import re
from pathlib import Path

_RX = re.compile(r"<!-- begin (?P<name>[\w-]+) -->\n.*?<!-- end (?P=name) -->\n", re.S)


def block(name: str, text: str) -> str:
    return f"<!-- begin {name} -->\n{text.rstrip()}\n<!-- end {name} -->\n"


def replace_section(path: Path, name: str, text: str) -> None:
    path = Path(path)
    doc = path.read_text() if path.exists() else ""
    new = block(name, text)
    rx = re.compile(rf"<!-- begin {re.escape(name)} -->\n.*?<!-- end {re.escape(name)} -->\n", re.S)
    doc = rx.sub(lambda _: new, doc) if rx.search(doc) else doc.rstrip() + "\n\n" + new
    path.write_text(doc)


def kept_sections(path: Path) -> str:
    path = Path(path)
    if not path.exists():
        return ""
    return "\n".join(m.group(0) for m in _RX.finditer(path.read_text()))
