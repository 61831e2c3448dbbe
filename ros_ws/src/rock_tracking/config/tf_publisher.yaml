# Defaults of the tf_publisher node (rock_tracking/nodes/tf_publisher.py; docs/tf.md).  Units in brackets.
# /tf: slope -> camera_optical from rock/camera_pose; /tf_static: survey -> slope, camera_optical -> imu.
tf_publisher:
  ros__parameters:
    template_path: ""              # template.json whose "origin" is the georeference origin (survey -> slope); "" = origin below
    origin: [0.0, 0.0, 0.0]        # georeference origin subtracted on load, used when template_path is "" [m]
    calibration_node: vio_fallback # node whose T_camera_imu parameter is the camera / IMU mounting; "" = T_camera_imu below
    # IMU -> camera_optical extrinsic, row-major 4x4 [m], used only when calibration_node is "" (the
    # simulator's tablet, like config/vio_fallback.yaml: set yours from the calibration)
    T_camera_imu: [0.999984388422625, 0.004370901982208807, 0.00348111000839207, -0.045, 0.004355671175013709, -0.9999809614910061, 0.004370901982208807, 0.02, 0.003500148517385944, -0.004355671175013709, -0.999984388422625, 0.004, 0.0, 0.0, 0.0, 1.0]
    calibration_retry_s: 0.5       # ask calibration_node again this often until it answers [s]
