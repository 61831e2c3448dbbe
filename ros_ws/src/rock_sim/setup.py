"""ament_python package rock_sim (see package.xml)."""

from setuptools import find_packages, setup

PACKAGE = "rock_sim"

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
        "scipy>=1.14,<2",
        "opencv-python-headless>=4.10,<6",
        "PyYAML>=6,<7",
        "open3d>=0.19,<0.21",
        "trimesh>=4.5,<6",
        "laspy[lazrs]>=2.5,<3",
        "numba<1,>=0.61",
        "tqdm<5,>=4.66",
        "xatlas>=0.0.11,<0.1",
    ],
    zip_safe=True,
    maintainer="RockAR developers",
    maintainer_email="dev@rockar.invalid",
    description=(
        "RockAR's simulator: synthetic fractured-cliff sites, DFN, survey, camera effects, trajectories, IMU, recorded sessions, and the synthetic scenes the benches share."
    ),
    license="GPL-2.0-or-later",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [],
    },
)
