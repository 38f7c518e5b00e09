# Parameters of the fusion_poly node (ROS 2 params file). Every value here is the built-in default.
# Run: fusion_poly_node --ros-args --params-file config/node.yaml   (see docs/node.md)
/**:
  ros__parameters:
    use_sim_time: false
    tracker_config: ""            # tracker YAML: path or file name in config/ ("" = nuscenes.yaml)
    input_format: table           # table (PointCloud2 detection tables) or vision_msgs (Detection3D/2DArray)
    cameras: [CAM_FRONT, CAM_FRONT_RIGHT, CAM_BACK_RIGHT, CAM_BACK, CAM_BACK_LEFT, CAM_FRONT_LEFT]
    class_names: [bicycle, bus, car, motorcycle, pedestrian, trailer, truck]   # wire class_id -> name
    frames:
      world: map                  # frame of the ego pose; tracks are published in it
      ego: base_link              # vehicle frame
    topics:
      detections_3d: lidar/detections
      ego_pose: ego/odometry
      detections_2d: "{camera}/detections"
      camera_info: "{camera}/camera_info"
      extrinsics: "{camera}/extrinsics"
    buffer:
      sync_tolerance: 0.05        # s
      async_window: 0.06          # s
      max_latency: 0.3            # s of node clock
      reset_jump: 1.0             # s
    pose:
      max_extrapolation: 0.1      # s
    poll_period: 0.01             # s
    diagnostics_period: 1.0       # s
    log_throttle: 5.0             # s
    limits:
      max_rows_3d: 1000           # best-scored rows kept per 3D table
      max_rows_2d: 300            # per camera message
      tick_budget: 0.1            # s: a longer input callback is an overrun (on /diagnostics)
    qos:
      input_depth: 10
      input_reliability: best_effort
      pose_depth: 100
      camera_info_durability: transient_local
    # Extrinsics from parameters instead of the extrinsics topic, T_ego<-camera as [x, y, z, qx, qy, qz, qw]:
    # extrinsics:
    #   CAM_FRONT: [1.70079, 0.01595, 1.51096, -0.50303, 0.49978, -0.49737, 0.49980]
