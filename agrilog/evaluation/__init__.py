"""Review of row passes: confidence against the in-row flag."""
