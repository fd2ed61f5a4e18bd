from setuptools import find_packages, setup

package_name = 'quad_smc'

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
        'Sliding mode controller of eq. (6)-(13) for quadrotor trajectory tracking, with its '
        'reference trajectories and gain synthesis.'
    ),
    license='Apache-2.0',
    entry_points={'console_scripts': ['smc_node = quad_smc.smc_node:main']},
)
