# GENERATED from the parameter schema in rock_tracking.nodes.tf_publisher -- do not edit by hand.
# Regenerate: python -m rock_msgs_py.params --write   (tables: docs/PARAMETERS.md)
# TF publisher: /tf slope -> camera_optical, /tf_static survey -> slope and camera_optical -> imu.
tf_publisher:
  ros__parameters:
    # --- parameters ---
    template_path: ''  # template.json whose 'origin' is the georeference origin (survey -> slope); '' = use the origin parameter (read-only)
    origin: [0.0, 0.0, 0.0]  # georeference origin subtracted on load, survey -> slope (used when template_path is '') [m] (read-only)
    calibration_node: vio_fallback  # node whose T_camera_imu parameter is the camera / IMU mounting (camera_optical -> imu); '' = this node's T_camera_imu (read-only)
    calibration_retry_s: 0.5  # ask calibration_node again this often until it answers [s] (read-only); [0.05, 60.0]
    # --- calibration ---
    T_camera_imu: [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # IMU -> camera_optical extrinsic, row-major 4x4, used when calibration_node is '' [m] (read-only)
