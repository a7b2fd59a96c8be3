"""Mapping by touch (odometry, contact surfaces, reconstruction, scoring); not built yet (issue 6)."""
