from setuptools import find_packages, setup

package_name = 'quad_sim'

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
    description=(
        'Quadrotor plant: the paper eq. (1) model and a full rigid body, a motor and '
        'propeller group, and impulse disturbances.'
    ),
    license='Apache-2.0',
    entry_points={'console_scripts': ['sim_node = quad_sim.sim_node:main']},
)
