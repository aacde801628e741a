"""Object classes: the KITTI set in the official checkpoints' order, and which of them move."""

# Order of the official YOLOPoint KITTI checkpoints (class_id = index). `DontCare` is never a class here.
KITTI_CLASSES: tuple[str, ...] = ("Pedestrian", "Car", "Truck", "Cyclist", "Misc", "Van", "Tram")

# Classes whose keypoints the dynamic filter drops by default (parked cars included: a box cannot tell).
DEFAULT_DYNAMIC_CLASSES: tuple[str, ...] = ("Pedestrian", "Car", "Truck", "Cyclist", "Van", "Tram")

# class_id of a training box that is neither an object nor background for the detector: KITTI's DontCare (and
# Person_sitting, which KITTI's evaluation neither counts nor penalises as a Pedestrian), COCO's crowd regions.
IGNORED_REGION = -1
