"""coopsense.cli.commands."""
