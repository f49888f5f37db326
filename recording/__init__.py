"""Sessions as MCAP files (the log format of ROS 2 and Foxglove): ``hmi-record`` and ``hmi-replay``."""
