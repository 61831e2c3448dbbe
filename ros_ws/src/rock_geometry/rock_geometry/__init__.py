"""rock_geometry: the ROS-free core of RockAR (SE(3) and pose maths, the pinhole camera model, the shared
file formats such as template.json, errors, thread helpers); numpy, numba and OpenCV only."""
