"""coopsense.cli.mission."""
