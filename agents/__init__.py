"""coopsense: agents."""
