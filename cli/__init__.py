"""coopsense: cli."""
