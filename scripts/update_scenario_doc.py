#!/usr/bin/env python3
"""Rewrite the key tables of docs/scenario-format.md from ``zpm.scenario.schema.FIELDS``.

Usage::

    python scripts/update_scenario_doc.py [DOC]     # default: docs/scenario-format.md

Each table follows a marker line ``<!-- keys of [SECTION] (generated): ... -->``;
the text around the tables is left alone.  Exit status 0 whether or not the
file changed (it says which), 1 when a section's marker is missing.
"""

from __future__ import annotations

import sys
from pathlib import Path

from zpm.scenario import schema_doc


def main(argv: list[str]) -> int:
    doc = Path(argv[0]) if argv else Path(__file__).resolve().parents[1] / "docs/scenario-format.md"
    try:
        changed = schema_doc.update_doc(doc)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 1
    print(f"{doc}: {'rewritten' if changed else 'already up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
