# vo_node (yolopoint_vo) parameters with their defaults, as `vo_node --params-yaml` writes them from the node's own
# declarations (test_vo_node keeps this file equal to that output); `vo_node --help` gives each one's range.
# Use: ros2 run yolopoint_ros vo_node --ros-args --params-file config/vo.yaml
# class_names is read-only and comes from the frontend (the checkpoint's classes).
yolopoint_vo:
  ros__parameters:
    # feature frontend: yolopoint, orb or sift
    frontend: "yolopoint"
    # YOLOPoint checkpoint (.pth.tar) of the yolopoint frontend; empty = the bundled YOLOPointN_synth
    weights: ""
    # keypoints per image of the orb and sift frontends
    num_features: 2000
    # torch device of the yolopoint frontend: auto, cpu or cuda
    device: "auto"
    # QoS of the image/camera_info subscriptions: sensor_data (best effort) or reliable
    input_qos: "sensor_data"
    # raw: sensor_msgs/Image on `image`; compressed: sensor_msgs/CompressedImage (JPEG/PNG) on `image/compressed`
    # (image_transport's name, after remapping `image`)
    image_transport: "raw"
    # true: the images are rectified (image_proc's image_rect, KITTI), P is used; false: raw images, keypoints are
    # undistorted with camera_info's D, R and P before matching
    rectified_images: true
    # left/right images kept while waiting for the other image of a stamp
    stereo_queue_size: 10
    # stereo: largest stamp difference of a left/right pair; 0 = identical stamps (hardware-synchronised cameras); for
    # free-running cameras keep it under half the frame period
    stereo_max_interval_s: 0.0
    # stereo: baseline (m) for a right camera_info whose P has no Tx (P[0,3] = 0); 0 = take it from the right
    # camera_info
    stereo_baseline_m: 0.0
    # frame_id of ~/odometry, ~/path and the parent of /tf
    odom_frame: "odom"
    # the robot's body frame (REP-105): child_frame_id of ~/odometry and /tf, parent of the camera frame (the image's
    # frame_id) on /tf_static
    base_frame: "base_link"
    # publish odom_frame -> base_frame on /tf per frame and base_frame -> camera on /tf_static
    publish_tf: true
    # mounting base_frame -> camera: the camera's position (m) in base_frame axes
    camera_mount_xyz: [0.0, 0.0, 0.0]
    # mounting base_frame -> camera: roll, pitch, yaw (rad) of the camera's body axes (x forward) in base_frame axes;
    # the optical rotation (z forward) is added
    camera_mount_rpy: [0.0, 0.0, 0.0]
    # ground robot: odometry constrained to x, y and yaw in odom_frame (z, roll and pitch zero, as rtabmap's
    # Force3DoF)
    planar: false
    # poses kept in ~/path (oldest dropped first)
    path_length: 1000
    # KITTI poses file (the camera's poses in odom, camera axes) written and flushed per frame; restarted by ~/reset
    # and a bag loop; empty = none
    trajectory_file: ""
    # stereo (left-right triangulation + PnP, metric) or mono (two-view initialisation, then PnP against triangulated
    # points: one scale, not metric)
    mode: "stereo"
    # boxes of the dynamic filter: model (the frontend's) or none (no filtering)
    box_source: "model"
    # class names whose boxes remove keypoints
    dynamic_classes: ["Pedestrian", "Car", "Truck", "Cyclist", "Van", "Tram"]
    # boxes grow by this many pixels on every side before filtering
    box_margin_px: 5.0
    # stereo: a dynamic box whose keypoints fit the motion of the static ones (a parked car) is static for the frame:
    # its keypoints are kept and its detection is not dynamic
    box_motion_check: true
    # largest L2 distance of a float-descriptor match (SuperPoint 0.7)
    max_l2_distance: 0.7
    # largest Hamming distance (bits) of a binary-descriptor match
    max_hamming_distance: 64
    # Lowe ratio test threshold; 0 disables it
    ratio_test: 0.0
    # stereo: largest |v_left - v_right| of a left-right match
    epipolar_tolerance_px: 1.5
    # stereo: smallest accepted disparity
    min_disparity_px: 1.0
    # stereo: largest accepted disparity
    max_disparity_px: 256.0
    # stereo: triangulated points farther than this are not used
    max_depth_m: 80.0
    # stereo: detect objects in the right image too; false: its keypoints only, masked through the left image's
    # dynamic keypoints carried over from the previous frame (less network work, but no faster since the pair runs as
    # two one-thread runs, and less accurate)
    stereo_right_boxes: true
    # stereo, model boxes: a left keypoint matching one that was dynamic in the previous frame on a near vehicle (a
    # box half the image tall) stays dynamic (a truck beside the camera its box cuts or misses, while tracked; always
    # on with stereo_right_boxes false)
    dynamic_carry_over: true
    # PnP RANSAC reprojection threshold
    pnp_reprojection_px: 1.0
    # PnP RANSAC iterations
    pnp_iterations: 200
    # PnP RANSAC confidence
    pnp_confidence: 0.999
    # refine the PnP pose with Levenberg-Marquardt on its inliers
    pnp_refine: true
    # stereo: a WEAK PnP step farther than this times dt squared (m/s²; 65: 0.65 m at 10 Hz) from the
    # constant-velocity prediction (a missed moving object) is refined from the prediction instead, or LOST with the
    # prediction as its step; 0 = off
    max_acceleration_mps2: 65.0
    # fewer inliers than this gives state WEAK (covariance inflated)
    min_inliers: 30
    # fewer matches/inliers than this gives state LOST
    lost_inliers: 8
    # mono initialisation: essential matrix estimator, ransac or usac
    essential_method: "ransac"
    # mono initialisation: essential matrix and homography RANSAC threshold
    essential_threshold_px: 1.0
    # mono initialisation: essential matrix RANSAC confidence
    essential_confidence: 0.999
    # mono: map (the scale fixed at initialisation, the first baseline's) or camera_height (metric: the ground plane
    # under the camera at mono_camera_height_m; a car on a flat road)
    scale_source: "map"
    # mono: length given to the first initialisation's baseline (the map's scale; metric only if it is the true
    # distance)
    mono_initial_baseline_m: 1.0
    # mono, scale_source camera_height: the camera's height above the ground (KITTI 1.65)
    mono_camera_height_m: 1.65
    # mono, scale_source camera_height: share of the way the scale moves toward each ground plane's
    mono_ground_gain: 0.3
    # mono: parallax an initialisation and a new map point need
    mono_min_parallax_deg: 1.0
    # mono: points an initialisation must triangulate
    mono_init_min_points: 50
    # mono: PnP and triangulation reprojection threshold
    mono_reprojection_px: 2.0
    # mono: refine PnP's pose jointly with its map points where the frame pair's motion was ambiguous
    mono_local_refinement: true
    # step used when LOST: constant_velocity or identity
    lost_motion: "constant_velocity"
    # step translation sigma at reference_inliers inliers
    sigma_translation_m: 0.02
    # step rotation sigma at reference_inliers inliers
    sigma_rotation_deg: 0.1
    # inlier count at which the step sigmas apply (they scale with 1/inliers)
    reference_inliers: 200
    # variance factor of a LOST step (whose sigmas are the guessed step's length and angle on top of a one-inlier
    # step's)
    lost_covariance_scale: 1.0
    # the yolopoint frontend's settings (the yolopoint.* parameters)
    yolopoint:
      # keypoint heatmap probability to keep a point; -1 = from the weights: the value the checkpoint carries (the
      # bundled model: 0.005), else the official 0.12
      detection_threshold: -1.0
      # keypoint NMS radius (px); -1 = from the weights: the value the checkpoint carries (the bundled model: 4), else
      # the official 8
      nms_radius: -1
      # points this close to the border are dropped (px)
      remove_borders: 4
      # best points kept per image; -1 keeps all
      max_keypoints: -1
      # each kept heatmap peak moved to its sub-pixel position (a parabola through the log heatmap and its neighbours,
      # per axis)
      subpixel: false
      # objectness x class score to keep a box; -1 = from the weights: the value the checkpoint carries (the bundled
      # model: 0.4), else the official 0.4
      conf_thres_box: -1.0
      # box NMS IoU threshold
      iou_thres_box: 0.45
      # box NMS across classes
      agnostic_nms: true
      # boxes kept per image
      max_det: 1000
      # crop (official centre crop to multiples of 32) or pad
      resize_mode: "crop"
      # half-precision network on CUDA
      fp16: false
      # how the network runs; auto = the fastest measured
      backend: "auto"
