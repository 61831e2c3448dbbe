"""Field calibration (issue 24): camera intrinsics, camera–IMU extrinsic and time offset, IMU noise; no rclpy.

- :mod:`.camera`: intrinsics from ChArUco / checkerboard views (``rockar calibrate camera`` / ``board``)
- :mod:`.camera_imu`: camera–IMU rotation, time offset, lever arm, biases (``rockar calibrate camera-imu``)
- :mod:`.imu_noise`: Allan variance noise densities (``rockar calibrate imu-noise``)
"""
