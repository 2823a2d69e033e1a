"""Object detectors for the spatially-adaptive attack."""
