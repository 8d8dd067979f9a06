"""`neudon fit` (not available yet)."""

from __future__ import annotations

import typer

from neudon_core.errors import NeudonError


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("fit", help="Not available yet: lands with the issue 'neudon fit'.", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
    def _cmd(ctx: typer.Context) -> None:
        raise NeudonError("`neudon fit` is not available yet in this version")
