"""Images: targets, corner and laser-line detection, saddle refinement, undistortion, image files."""
