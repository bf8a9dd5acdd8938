"""The key tables of ``docs/scenario-format.md``, generated from the scenario schema.

:func:`markdown_table` writes one section's table from :data:`zpm.scenario.schema.FIELDS`;
:func:`check_doc` says where the document differs (a test), :func:`update_doc`
rewrites its tables (``scripts/update_scenario_doc.py``).
"""

from __future__ import annotations

import re
from pathlib import Path

from zpm.scenario.schema import OPTIONAL, REQUIRED, SECTIONS, Field, fields_of

__all__ = ["check_doc", "markdown_table", "update_doc"]

_TOP = "top level"  # the marker's name of the top-level table
_HEADER = "| key | type | default | unit | meaning |\n|---|---|---|---|---|\n"
_MARKER = re.compile(r"^<!-- keys of \[(?P<path>[^\]]*)\] \(generated\): [^\n]* -->\n", re.M)


def _doc_default(f: Field) -> str:
    if f.doc_default is not None:
        return f.doc_default
    if f.default is REQUIRED:
        return "R"
    if f.default is OPTIONAL:
        return "none"
    return f"`{f.kind.write(f.default)}`"


def markdown_table(section: str) -> str:
    """The docs' key table of ``section`` (``""``: the top level), generated from :data:`FIELDS`.

    ``R`` in the default column marks a required key.
    """
    rows = [
        f"| `{f.key}` | {f.kind.doc} | {_doc_default(f)} | {f.unit or '–'} | {f.doc} |\n"
        for f in fields_of(section)
    ]
    return _HEADER + "".join(rows)


def _marker(section: str) -> str:
    """The line after which the docs hold the key table of ``section``."""
    name = section or _TOP
    return f"<!-- keys of [{name}] (generated): scripts/update_scenario_doc.py -->\n"


def _documented() -> list[str]:
    return [s.path for s in SECTIONS if s.documented_with is None]


def _tables_in(text: str) -> dict[str, tuple[int, int]]:
    """Section path -> (start, end) of the table after its marker in ``text``."""
    out = {}
    for m in _MARKER.finditer(text):
        end = m.end()
        while text.startswith("|", end):
            newline = text.find("\n", end)
            end = len(text) if newline < 0 else newline + 1
        path = m.group("path")
        out["" if path == _TOP else path] = (m.end(), end)
    return out


def check_doc(text: str) -> list[str]:
    """What differs between the key tables of a docs/scenario-format.md text and the schema."""
    found = _tables_in(text)
    problems = [f"no table for [{p}]" for p in _documented() if p not in found]
    problems += [f"a table for [{p}], not a section" for p in found if p not in _documented()]
    for path, (start, end) in found.items():
        if path in _documented() and text[start:end] != markdown_table(path):
            problems.append(f"the table of [{path}] differs from zpm.scenario.schema")
    return problems


def update_doc(path: str | Path) -> bool:
    """Rewrite the key tables of ``path`` (docs/scenario-format.md) from the schema.

    Every documented section's table must already be there, after its marker line;
    returns whether the file changed.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    found = _tables_in(text)
    missing = [s for s in _documented() if s not in found]
    if missing:
        raise ValueError(
            f"{p}: no key table for {', '.join(f'[{s}]' for s in missing)}; "
            f"add a line {_marker(missing[0]).strip()!r} where it belongs"
        )
    new = text
    for section, (start, end) in sorted(found.items(), key=lambda kv: -kv[1][0]):
        new = new[:start] + markdown_table(section) + new[end:]
    if new != text:
        p.write_text(new, encoding="utf-8")
    return new != text
