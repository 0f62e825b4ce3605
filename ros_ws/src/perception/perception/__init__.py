"""Object poses from RGB-D images with OpenCV."""
