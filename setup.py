from glob import glob

from setuptools import find_packages, setup

PACKAGE = "radar_bias"

# one executable per pipeline stage, so that stages run as separate processes
NODES = {
    "association": "radar_bias.nodes.association:main",
    "tracker": "radar_bias.nodes.tracker:main",
    "estimator": "radar_bias.nodes.estimator:main",
    "corrector": "radar_bias.nodes.corrector:main",
    "replay": "radar_bias.nodes.replay:main",
    "record": "radar_bias.nodes.record:main",
    "asterix_in": "radar_bias.nodes.asterix_in:main",
    "asterix_out": "radar_bias.nodes.asterix_out:main",
    "watchdog": "radar_bias.nodes.watchdog:main",
    "demo_talker": "radar_bias.nodes.demo_talker:main",
    "demo_listener": "radar_bias.nodes.demo_listener:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/asterix", glob("config/asterix/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="radar_bias maintainers",
    maintainer_email="radar-bias@example.org",
    description="Radar systematic-error estimation from overlapping coverage (ROS 2 Jazzy)",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": ["radar-bias = radar_bias.cli:main"]
        + [f"{name} = {target}" for name, target in NODES.items()],
    },
)
