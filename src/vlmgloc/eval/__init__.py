"""vlmgloc.eval."""
