"""rock_geometry: the ROS-free core of RockAR (SE(3) and pose maths, the pinhole camera model, the shared
file formats such as template.json, errors, thread helpers, mesh ray casting); numpy, numba, OpenCV and Embree only."""
