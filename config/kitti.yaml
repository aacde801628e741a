# KITTI odometry settings (gray stereo pair image_0/image_1), on top of config/vo.yaml.
# Replay a bag written by kitti_to_bag:
#   bag_player BAG --wait-for-subscribers &
#   vo_node --ros-args --params-file config/vo.yaml --params-file config/kitti.yaml \
#     -r left/image_rect:=/kitti/camera_gray_left/image_raw -r left/camera_info:=/kitti/camera_gray_left/camera_info \
#     -r right/image_rect:=/kitti/camera_gray_right/image_raw -r right/camera_info:=/kitti/camera_gray_right/camera_info
yolopoint_vo:
  ros__parameters:
    mode: "stereo"
    # bag_player publishes reliably; a reliable subscription loses no frame of a replay.
    input_qos: "reliable"
    # KITTI street scenes: points beyond ~80 m have sub-pixel disparity at the 0.54 m baseline.
    max_depth_m: 80.0
    max_disparity_px: 256.0
    box_source: "model"
    dynamic_classes: ["Pedestrian", "Car", "Truck", "Cyclist", "Van", "Tram"]
    # With mode:=mono (one camera: remap image, camera_info): metres from the road, KITTI's cameras being 1.65 m
    # above it (README, "Mono on held-out and fresh seeds").
    scale_source: "camera_height"
    mono_camera_height_m: 1.65
