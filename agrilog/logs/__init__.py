"""Robot logs behind one interface: MCAP, ROS 1 bags and rosbag2 read, described and written."""
