"""Command-line commands of the ``marsopnav.model`` stage, added to the main app by ``marsopnav/cli.py``."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the top-level ``marsopnav`` app."""
