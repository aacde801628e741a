# A 2D pose: a position and a rotation angle theta (radians).
Point2D position
float64 theta
