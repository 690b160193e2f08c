from setuptools import setup

package_name = "omniguide_fpga_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=["omniguide_fpga_bridge"],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="OmniGuide maintainers",
    maintainer_email="maintainers@omniguide.dev",
    description="QEP/DAC bridge node emulating the SoPC register map of Chapter 4.",
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "bridge = omniguide_fpga_bridge.bridge_node:main",
    ]},
)
