"""The attacked system: CNN-feature RGB-D SLAM."""
