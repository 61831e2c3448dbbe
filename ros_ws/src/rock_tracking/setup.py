"""ament_python package rock_tracking (see package.xml)."""

from glob import glob
from pathlib import Path

from setuptools import Extension, find_packages, setup

PACKAGE = "rock_tracking"

# The C kernels: every PACKAGE/**/NAME.c is the extension module PACKAGE.….NAME, built in place by the editable
# install (rock_geometry.native.load imports them). No -march=native and no -ffast-math: the results must not
# depend on the build machine's vector unit or on reassociated sums (the same bag replays to the same poses).
# A kernel may carry gcc's target_clones (a baseline and an AVX2 build, picked when the module loads) where the
# wider unit only runs the same operations more at a time: overlay/_splat.c's splat loop (no FMA is enabled).
COMPILE_ARGS = ["-O3", "-std=c11", "-fno-math-errno", "-Wall", "-Wno-unused-function"]
NATIVE = [
    Extension(".".join(Path(src).with_suffix("").parts), [src], extra_compile_args=COMPILE_ARGS)
    for src in sorted(glob(PACKAGE + "/**/*.c", recursive=True))
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
    ],
    install_requires=[
        "setuptools",
        "numpy>=2.1,<3",
        "scipy>=1.14,<2",
        "opencv-python-headless>=4.10,<6",
        "PyYAML>=6,<7",
        "numba>=0.61,<1",
        "threadpoolctl>=3.5,<4",
        "matplotlib>=3.9,<4",
        "tqdm>=4.66,<5",
        "psutil>=6,<8",
        "imageio>=2.36,<3",
        "imageio-ffmpeg>=0.5,<0.9",
        "mcap>=1.2,<2",
        "rosbags>=0.10,<0.12",
        "foxglove-sdk>=0.30,<0.31",
        "websockets>=14,<18",
        "aiohttp>=3.10,<4",
        "pyproj>=3.6,<4",
        "laspy>=2.5,<3",
        "playwright>=1.49,<2",
    ],
    ext_modules=NATIVE,
    package_data={PACKAGE: ["data/*", "data/**/*", "view/static/*"]},
    zip_safe=False,
    maintainer="RockAR developers",
    maintainer_email="dev@rockar.invalid",
    description=(
        "Online RockAR: camera/IMU ingest, edge tracker, VIO fallback, overlay renderer, record/replay, the rockar launcher and CLI."
    ),
    license="GPL-2.0-or-later",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "camera_imu_ingest = rock_tracking.nodes.ingest:main",
            "edge_tracker = rock_tracking.nodes.edge_tracker:main",
            "vio_fallback = rock_tracking.nodes.vio_fallback:main",
            "overlay_renderer = rock_tracking.nodes.overlay_renderer:main",
            "bag_recorder = rock_tracking.nodes.recorder:main",
            "bag_player = rock_tracking.nodes.player:main",
            "topic_monitor = rock_tracking.nodes.topic_monitor:main",
            "tf_publisher = rock_tracking.nodes.tf_publisher:main",
            "foxglove_bridge = rock_tracking.nodes.foxglove_bridge:main",
            "field_view = rock_tracking.nodes.field_view:main",
        ],
    },
)
