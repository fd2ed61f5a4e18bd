from setuptools import find_packages, setup

package_name = 'quad_mocap_bridge'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},
    zip_safe=False,
    maintainer='quad-smc maintainers',
    maintainer_email='maintainers@quad-smc.dev',
    description='VICON-style motion capture bridge and MAVLink link to a flight controller.',
    license='Apache-2.0',
    entry_points={'console_scripts': ['bridge_node = quad_mocap_bridge.bridge_node:main']},
)
