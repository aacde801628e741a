"""Training YOLOPoint: synthetic shapes (MagicPoint), homographic adaptation, the joint loss and the loop."""
