"""Auto-labelling of frames from the rows' end points, and the splits that follow the rows' roles."""
