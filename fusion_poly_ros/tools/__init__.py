"""DDS command-line tools standing in for ros2cli and rosbag2 (no wheels): echo, play, topics."""
