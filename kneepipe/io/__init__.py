"""File I/O: the only place where files are read or written (atomically) and px/voxels become mm."""
