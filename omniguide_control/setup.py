from setuptools import setup

package_name = "omniguide_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=["omniguide_control"],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="OmniGuide maintainers",
    maintainer_email="maintainers@omniguide.dev",
    description="Adaptive backstepping controller node.",
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "controller = omniguide_control.controller_node:main",
    ]},
)
