"""vlmgloc.sim."""
