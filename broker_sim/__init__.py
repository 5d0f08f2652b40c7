"""coopsense: broker_sim."""
