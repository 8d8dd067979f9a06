"""`neudon prepare` (not available yet)."""

from __future__ import annotations

import typer

from neudon_core.errors import NeudonError


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("prepare", help="Not available yet: lands with the issue 'neudon prepare'.", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
    def _cmd(ctx: typer.Context) -> None:
        raise NeudonError("`neudon prepare` is not available yet in this version")
