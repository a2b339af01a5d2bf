"""Review whole runs and seasons: where could the row tracking not be trusted, and why."""
