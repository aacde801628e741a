# A 2D point, in pixels for an image.
float64 x
float64 y
