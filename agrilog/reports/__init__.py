"""Rendering of plain data into the self-contained HTML page every report shares."""
