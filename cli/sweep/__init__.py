"""coopsense.cli.sweep: many missions at once (`coopsense sweep`, `reproduce --seeds`)."""
