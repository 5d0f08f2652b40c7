"""coopsense: protocol."""
