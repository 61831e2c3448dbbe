# RockAR on a real rugged tablet: USB (V4L2) camera + the tablet's IIO accelerometer/gyroscope.
#
#   rockar prepare all --config my_site.yaml --out ~/rockar/site     # once, at the office
#   rockar launch ros_ws/src/rock_tracking/config/graph_tablet.yaml  # in the field
#
# Edit the paths marked EDIT before fieldwork:
#   - camera.calibration_yaml: your camera's calibration (rockar calibrate camera; same resolution);
#   - calibration_file (vio_fallback): the camera-IMU calibration (rockar calibrate camera-imu, docs/CALIBRATION.md);
#   - template_path / directory: the outputs of `rockar prepare all`.
# The field default keeps all DDS traffic on the tablet (LOCALHOST). To view or record from a laptop,
# see the README section "Networking and security" (explicit opt-in; no DDS Security in this build).
graph: rockar_tablet
ros_domain_id: 42
discovery_range: LOCALHOST
restart: {policy: on-failure, max_restarts: 10, window_s: 120, backoff_s: 0.5, backoff_max_s: 8}
stop_timeout_s: 15
nodes:
  - name: camera_imu_ingest
    package: rock_tracking
    executable: camera_imu_ingest
    params_file: pkg://rock_tracking/config/camera_imu_ingest.yaml
    parameters:
      camera.source: v4l2
      camera.device: /dev/video0
      camera.width: 640
      camera.height: 480
      camera.fps: 30.0
      camera.fourcc: MJPG
      camera.calibration_yaml: ~/rockar/camera_640x480.yaml     # EDIT
      imu.source: iio
      imu.iio_root: /sys/bus/iio/devices
      publish_ground_truth: false
  - name: susceptibility_map_server
    package: rock_susceptibility
    executable: susceptibility_map_server
    params_file: pkg://rock_susceptibility/config/susceptibility_map_server.yaml
    parameters:
      directory: ~/rockar/site/susceptibility                   # EDIT
      template: ~/rockar/site/template/template.json            # EDIT
      voxel_size_m: 0.05
    nice: 5                            # off the camera -> overlay path: lower CPU priority
  - name: edge_tracker
    package: rock_tracking
    executable: edge_tracker
    params_file: pkg://rock_tracking/config/edge_tracker.yaml
    parameters:
      template_path: ~/rockar/site/template/template.json       # EDIT
    remap: {camera/image_raw: camera/image_mono}  # grey frames from the ingest node (publish_mono)
  - name: vio_fallback
    package: rock_tracking
    executable: vio_fallback
    params_file: pkg://rock_tracking/config/vio_fallback.yaml
    parameters:
      calibration_file: ""    # EDIT: ~/rockar/tablet_calibration.yaml (docs/CALIBRATION.md); "" = nominal mounting, warned
    remap: {camera/image_raw: camera/image_mono}
  - name: overlay_renderer
    package: rock_tracking
    executable: overlay_renderer
    params_file: pkg://rock_tracking/config/overlay_renderer.yaml
    parameters:
      guide.template: ~/rockar/site/template/template.json      # EDIT (the guide ghost at the initial pose)
  - name: field_view                   # the tablet's AR screen: `rockar view` opens it (127.0.0.1 only unless
    package: rock_tracking             # the remote switch is on; then a token, see docs/FIELD_VIEW.md)
    executable: field_view
    params_file: pkg://rock_tracking/config/field_view.yaml
    parameters:
      prepared_dir: ~/rockar/site                               # EDIT: tap queries, legend, field notes
    nice: 5                            # off the camera -> overlay path
  - name: tf_publisher                 # /tf, /tf_static (docs/tf.md); T_camera_imu from vio_fallback
    package: rock_tracking
    executable: tf_publisher
    params_file: pkg://rock_tracking/config/tf_publisher.yaml
    parameters:
      template_path: ~/rockar/site/template/template.json       # EDIT (its origin: survey -> slope)
    nice: 5
  - name: foxglove_bridge            # the live graph in the Foxglove app: ws://127.0.0.1:8765 (docs/foxglove.md)
    package: rock_tracking
    executable: foxglove_bridge
    params_file: pkg://rock_tracking/config/foxglove_bridge.yaml
    parameters:
      origin_file: ~/rockar/site/template/template.json         # EDIT (the survey -> slope transform)
    nice: 5                            # a viewer: off the camera -> overlay path
  - name: bag_recorder
    package: rock_tracking
    executable: bag_recorder
    params_file: pkg://rock_tracking/config/bag_recorder.yaml
    parameters:
      output: ""                       # '' = rockar_<date>_<time> in the working directory
      all: true                        # everything the graph publishes; nothing recorded is lost
      exclude_regex: "^/(rosout|parameter_events|camera/image_mono)$"  # the grey frames are the rgb8 ones' luma
      split_duration_s: 300.0
    restart: {policy: always}
