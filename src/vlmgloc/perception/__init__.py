"""vlmgloc.perception."""
