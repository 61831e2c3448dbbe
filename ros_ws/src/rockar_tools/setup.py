"""ament_python package rockar_tools (see package.xml)."""

from setuptools import find_packages, setup

PACKAGE = "rockar_tools"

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
        "PyYAML>=6,<7",
        "psutil>=6,<8",
        "aiohttp>=3.10,<4",
        "matplotlib>=3.9,<4",
        "imageio>=2.36,<3",
        "playwright>=1.49,<2",
        "opencv-python-headless<6,>=4.10",
        "scipy<2,>=1.14",
        "tqdm<5,>=4.66",
        "laspy>=2.5,<3",
        "distributed>=2026.1",
    ],
    zip_safe=True,
    maintainer="RockAR developers",
    maintainer_email="dev@rockar.invalid",
    description=(
        "RockAR's tools: the rockar command line, benches, evaluations, the demo, the session report, overlay video and the test runner."
    ),
    license="GPL-2.0-or-later",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "rockar = rockar_tools.cli:main",
        ],
    },
)
