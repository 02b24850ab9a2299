"""vlmgloc.filter."""
