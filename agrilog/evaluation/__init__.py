"""Review of row passes: the opening every review shares, and confidence against the in-row flag."""
