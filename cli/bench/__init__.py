"""coopsense.cli.commands.bench."""
