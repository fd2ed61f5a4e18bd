from glob import glob

from setuptools import find_packages, setup

package_name = 'quad_tools'

# The repository's config/ folder is installed to share/quad_tools/config, so that a full ROS
# install finds airframes, presets and scenarios by name. colcon requires data_files to be
# relative to the package and (with --symlink-install) re-creates them under build/<pkg>/, so a
# '../../config' path would be mirrored into ros2_ws/config; `config` here is a symlink to
# ../../config (the repository's config/) instead.
config_files = [
    (f'share/{package_name}/config/{kind}', sorted(glob(f'config/{kind}/*.yaml')))
    for kind in ('airframes', 'controllers', 'scenarios')
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', ['launch/fly.launch.py']),
        *config_files,
    ],
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},
    zip_safe=False,
    maintainer='quad-smc maintainers',
    maintainer_email='maintainers@quad-smc.dev',
    description='Scenario runner, metrics, reports and plots for the quadrotor SMC suite.',
    license='Apache-2.0',
    entry_points={'console_scripts': ['quad = quad_tools.cli:main',
                                      'recorder_node = quad_tools.recorder_node:main']},
)
