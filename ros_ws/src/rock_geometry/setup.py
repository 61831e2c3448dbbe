"""ament_python package rock_geometry (see package.xml)."""

from setuptools import find_packages, setup

PACKAGE = "rock_geometry"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=[
        "setuptools",
        "numpy>=2.1,<3",
        "opencv-python-headless>=4.10,<6",
        "PyYAML>=6,<7",
        "numba>=0.61,<1",
        "embreex>=4.4,<5",
        "trimesh>=4.5,<6",
    ],
    zip_safe=True,
    maintainer="RockAR developers",
    maintainer_email="dev@rockar.invalid",
    description=(
        "RockAR's ROS-free core: SE(3) and pose maths, the pinhole camera model, the shared file formats (template.json), errors and mesh ray casting; numpy/numba/OpenCV/Embree only."
    ),
    license="GPL-2.0-or-later",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [],
    },
)
