from setuptools import setup

package_name = "omniguide_localization"

setup(
    name=package_name,
    version="0.1.0",
    packages=["omniguide_localization"],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="OmniGuide maintainers",
    maintainer_email="maintainers@omniguide.dev",
    description="ZigBee reader emulator, localizer and EKF fusion nodes.",
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "zigbee_emulator = omniguide_localization.zigbee_emulator_node:main",
        "localizer = omniguide_localization.localizer_node:main",
        "ekf = omniguide_localization.ekf_node:main",
    ]},
)
