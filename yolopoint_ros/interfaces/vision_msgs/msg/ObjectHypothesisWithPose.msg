# A class hypothesis and the object's pose with covariance.
ObjectHypothesis hypothesis
geometry_msgs/PoseWithCovariance pose
