"""Pure geometry: rigid transforms, fits, projections, mesh queries (no file I/O)."""
