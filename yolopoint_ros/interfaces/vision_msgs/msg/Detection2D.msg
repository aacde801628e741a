# One detected object: its class hypotheses and its 2D bounding box.
std_msgs/Header header
ObjectHypothesisWithPose[] results
BoundingBox2D bbox
string id
