"""ament_python package rock_susceptibility (see package.xml)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "rock_susceptibility"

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
        "scipy>=1.14,<2",
        "opencv-python-headless>=4.10,<6",
        "PyYAML>=6,<7",
        "numba>=0.61,<1",
        "open3d>=0.19,<0.21",
        "trimesh>=4.5,<6",
        "matplotlib>=3.9,<4",
        "tqdm>=4.66,<5",
        "mplstereonet>=0.6,<0.7",
        "laspy[lazrs]>=2.5,<3",
        "dask>=2026.1",
        "distributed>=2026.1",
    ],
    zip_safe=True,
    maintainer="RockAR developers",
    maintainer_email="dev@rockar.invalid",
    description=(
        "Offline rock slope analysis: discontinuities, kinematic rockfall susceptibility, tracking template; the map server node."
    ),
    license="GPL-2.0-or-later",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "susceptibility_map_server = rock_susceptibility.nodes.map_server:main",
        ],
    },
)
