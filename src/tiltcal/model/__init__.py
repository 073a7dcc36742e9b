"""The camera model: parameters and their layout, rotations, projection and its inverse, point sets, covariances."""
