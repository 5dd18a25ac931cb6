"""Camera localisation from 2D-3D correspondences (``pnp``): EPnP, RANSAC, refinement."""
