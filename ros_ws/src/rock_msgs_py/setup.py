"""ament_python package rock_msgs_py (see package.xml)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "rock_msgs_py"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
    ],
    package_data={PACKAGE: ["data/*", "data/**/*"]},
    install_requires=[
        "setuptools",
        "numpy>=2.1,<3",
        "opencv-python-headless>=4.10,<6",
        "PyYAML>=6,<7",
        "numba>=0.61,<1",
        "simplejpeg>=1.8,<2",
    ],
    zip_safe=True,
    maintainer="RockAR developers",
    maintainer_email="dev@rockar.invalid",
    description=(
        "Shared RockAR interface: numpy conversions for standard ROS 2 messages, camera model, pose helpers, topic/frame/QoS contract."
    ),
    license="GPL-2.0-or-later",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [],
    },
)
