"""Tandem's camera detector: a person's wrist from a RealSense RGB-D camera,
as a `geometry_msgs/PointStamped` in the robot's `base` frame on
`/camera_{name}/wrist`, the topic `tandem serve --ros` fuses (Sec. V-A of
the paper: two RGB-D cameras, skeletons per view, a Kalman filter at 30 Hz).

Data flow, one process per camera:

    frames (pyrealsense2, or a directory: `frames.py`)
      -> the wrist pixel (MediaPipe Pose, landmark 16: `pose.py`)
      -> its depth and 3D point in the camera (`geometry.py`)
      -> the base frame (the camera's pose in the workcell file: `workcell.py`)
      -> `/camera_{name}/wrist` (rclpy: `publish.py`)

`calibrate.py` finds a camera's pose from a ChArUco board at a known pose and
writes it into the workcell file. `cli.py` is the command line.
"""


class DetectorError(Exception):
    """What went wrong, said in one line for the person at the terminal."""
