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
    install_requires=["setuptools"],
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
