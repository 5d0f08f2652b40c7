"""coopsense.cli.reliability.checks."""
