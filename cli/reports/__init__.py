"""coopsense.cli.reports."""
