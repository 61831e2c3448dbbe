# The SIMULATED tablet (rock_sim.imu.sim_calibration): for the demo, benches and sim replays only.
# RockAR camera-IMU calibration (rock_tracking.vio.calibration); use it with the vio_fallback
# node's calibration_file parameter (see docs/CALIBRATION.md)
rockar_calibration: 1
T_camera_imu: [0.999984388422625, 0.004370901982208807, 0.00348111000839207, -0.045,
  0.004355671175013709, -0.9999809614910061, 0.004370901982208807, 0.02, 0.003500148517385944,
  -0.004355671175013709, -0.999984388422625, 0.004, 0.0, 0.0, 0.0, 1.0]
camera_time_offset_s: 0.012
gyro_noise_density: 0.00017
accel_noise_density: 0.002
gyro_bias_random_walk: 2.0e-05
accel_bias_random_walk: 0.0003
estimated: {rotation: true, time_offset: true, lever_arm: true, noise: true}
source: simulator (rock_sim.imu)
