# A 2D box: its centre (and rotation) and its full size along x and y, in pixels for an image.
Pose2D center
float64 size_x
float64 size_y
