"""Motion capture bridge: pose conditioning and the ROS node that republishes vrpn_mocap-style."""
