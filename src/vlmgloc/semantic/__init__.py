"""vlmgloc.semantic."""
