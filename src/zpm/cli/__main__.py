"""``python -m zpm.cli``: the ``zpm`` command."""

from zpm.cli import main

main()
