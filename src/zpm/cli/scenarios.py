"""``zpm scenarios``: the built-in scenarios."""

from __future__ import annotations

import click

from zpm import scenario


@click.command("scenarios")
def scenarios_cmd() -> None:
    """List the built-in scenarios with one-line descriptions."""
    entries = scenario.builtins()
    width = max((len(name) for name, _ in entries), default=0)
    for name, description in entries:
        click.echo(f"{name:<{width}}  {description}".rstrip())
