"""The odometry service (``umi_odom``): the task-frame base pose from sim truth, iPhone ARKit or OptiTrack NatNet."""
