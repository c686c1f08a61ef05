"""A fake Panda for the ROS bridge tests: a ROS 1 node speaking the bridge's topics.

- follows the last equilibrium pose (PoseStamped) as a first-order system with
  time constant ``--tau-s``, and publishes its pose as PoseStamped on
  ``--state-topic`` at ``--rate-hz`` (skipped while ``--pause-file`` exists: a
  stalled state publisher);
- publishes the finger opening (JointState) following the Float64 gripper command;
- publishes two synthetic cameras at a fifth of the rate: camera 0 rgb8, solid
  (0, 200, 0); camera 1 bgr8 with padded rows, solid RGB (200, 0, 0) (so a
  missing channel swap shows), both ``--camera-size`` WxH;
- appends every message it receives to ``--record`` as JSON lines:
  ``{"kind": "equilibrium", "pose": [7], "frame_id", "caller", "t"}``,
  ``{"kind": "gripper", "value", "caller", "t"}``, ``{"kind": "recover", ...}``;
  ``caller`` is the publishing node, so a test can tell bridges apart.

Run: ``python tests/ros_fake_arm.py --record FILE`` with ROS_MASTER_URI set.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import threading
import time

import numpy as np
import rospy
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Empty, Float64

from latentnn.robot.safety import check_pose, quat_slerp


class FakeArm:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.pose = check_pose(np.array([float(v) for v in args.start_pose.split(",")]))
        self.target = self.pose.copy()
        self.gripper = -1.0
        self.opening = 0.08
        self._lock = threading.Lock()  # callbacks run on one thread per topic
        self._record = open(args.record, "a", buffering=1)
        w, h = (int(v) for v in args.camera_size.split("x"))
        self.images = [
            self._image(w, h, "rgb8", (0, 200, 0), 0),
            self._image(w, h, "bgr8", (0, 0, 200), 4),
        ]  # bgr bytes of RGB red
        self.state_pub = rospy.Publisher(args.state_topic, PoseStamped, queue_size=1)
        self.finger_pub = rospy.Publisher(args.gripper_state_topic, JointState, queue_size=1)
        self.camera_pubs = [
            rospy.Publisher(t, Image, queue_size=1) for t in args.camera_topics.split(",")
        ]
        rospy.Subscriber(args.equilibrium_topic, PoseStamped, self.on_equilibrium)
        rospy.Subscriber(args.gripper_command_topic, Float64, self.on_gripper)
        rospy.Subscriber(args.recover_topic, Empty, self.on_recover)

    def _image(self, w: int, h: int, encoding: str, pixel, pad: int) -> Image:
        row = bytes(pixel) * w + bytes(pad)
        return Image(height=h, width=w, encoding=encoding, step=len(row), data=row * h)

    def _write(self, entry: dict, msg) -> None:
        entry.update(caller=msg._connection_header.get("callerid", "?"), t=time.time())
        with self._lock:
            self._record.write(json.dumps(entry) + "\n")

    def on_equilibrium(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        pose = [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
        self._write({"kind": "equilibrium", "pose": pose, "frame_id": msg.header.frame_id}, msg)
        self.target = check_pose(np.array(pose))

    def on_gripper(self, msg: Float64) -> None:
        self._write({"kind": "gripper", "value": msg.data}, msg)
        self.gripper = float(msg.data)

    def on_recover(self, msg: Empty) -> None:
        self._write({"kind": "recover"}, msg)

    def run(self) -> None:
        dt = 1.0 / self.args.rate_hz
        alpha = 1.0 - math.exp(-dt / self.args.tau_s)  # first-order step response per tick
        rate, tick = rospy.Rate(self.args.rate_hz), 0
        while not rospy.is_shutdown():
            target = self.target
            self.pose = np.concatenate(
                [
                    self.pose[:3] + alpha * (target[:3] - self.pose[:3]),
                    quat_slerp(self.pose[3:], target[3:], alpha),
                ]
            )
            wanted = 0.08 * (1.0 - self.gripper) / 2.0
            self.opening += alpha * (wanted - self.opening)
            stamp = rospy.Time.now()
            if not os.path.exists(self.args.pause_file):
                msg = PoseStamped()
                msg.header.stamp, msg.header.frame_id = stamp, self.args.frame_id
                x, y, z, qx, qy, qz, qw = (float(v) for v in self.pose)
                msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
                o = msg.pose.orientation
                o.x, o.y, o.z, o.w = qx, qy, qz, qw
                self.state_pub.publish(msg)
            half = self.opening / 2
            self.finger_pub.publish(JointState(name=["finger1", "finger2"], position=[half, half]))
            if tick % 5 == 0:
                for pub, img in zip(self.camera_pubs, self.images):
                    img.header.stamp = stamp
                    pub.publish(img)
            tick += 1
            rate.sleep()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--record", required=True)
    p.add_argument("--pause-file", default="/nonexistent")
    p.add_argument("--equilibrium-topic", default="/fake/equilibrium_pose")
    p.add_argument("--state-topic", default="/fake/ee_pose")
    p.add_argument("--camera-topics", default="/fake/camera0,/fake/camera1")
    p.add_argument("--gripper-command-topic", default="/fake/gripper_command")
    p.add_argument("--gripper-state-topic", default="/fake/gripper_joints")
    p.add_argument("--recover-topic", default="/fake/error_recovery")
    p.add_argument("--frame-id", default="panda_link0")
    p.add_argument("--start-pose", default="0.45,0,0.25,1,0,0,0")
    p.add_argument("--camera-size", default="40x30")
    p.add_argument("--rate-hz", type=float, default=50.0)
    p.add_argument("--tau-s", type=float, default=0.05)
    args = p.parse_args()
    rospy.init_node("fake_arm")
    try:
        FakeArm(args).run()
    except rospy.ROSInterruptException:
        pass  # shut down (SIGINT / SIGTERM)


if __name__ == "__main__":
    main()
