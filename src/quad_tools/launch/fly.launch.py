"""``ros2 launch quad_tools fly.launch.py scenario:=NAME bag:=PATH [realtime:=true]``: the node
suite of a scenario.

Full ROS installs only (launch is not on PyPI). It starts exactly the nodes, parameters and
recorded topics that ``./quad fly`` starts, from the same scenario file, through the same code.
"""

from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from quad_tools.scenario import load_scenario
from quad_tools.wiring import nodes


def _suite(context):
    scenario, path = load_scenario(LaunchConfiguration('scenario').perform(context))
    bag = Path(LaunchConfiguration('bag').perform(context))
    lockstep = LaunchConfiguration('realtime').perform(context).lower() != 'true'
    return [Node(package=s.package, executable=s.executable, name=s.name,
                 parameters=[s.params], output='screen')
            for s in nodes(scenario, path, bag, lockstep)]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('scenario', default_value='demo',
                              description='a path, or a name in config/scenarios/'),
        DeclareLaunchArgument('bag', default_value='rosbag2_quad_fly',
                              description='the bag folder the recorder writes (must not exist)'),
        DeclareLaunchArgument('realtime', default_value='false',
                              description='step on the wall clock instead of in lockstep'),
        OpaqueFunction(function=_suite),
    ])
