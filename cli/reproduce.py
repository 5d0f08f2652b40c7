"""`coopsense reproduce`: the paper's section 5 from the reference simulation."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def reproduce() -> None:
        """Regenerate the paper's figures 4-9 (placeholder until written)."""
        raise typer.Exit(code=2)
