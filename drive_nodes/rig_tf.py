"""rig_tf: publish a rig file's cameras as static transforms (base_frame -> each optical
frame) on /tf_static, so rviz, tf2 and perception / indicator_fusion (use_tf) see the rig a
rig file describes (docs/rig.md). Run: ``python -m multicam_drive.drive_nodes.rig_tf
--ros-args -p rig_file:=config/rig_sim.yaml``.

Needs tf2_ros (tf2_msgs' TFMessage type and the static broadcaster), which a ROS install has
and PyPI has not: without it the node says so and exits with status 2. On a robot with a
URDF (robot_state_publisher) this node is not needed; the URDF's optical frames are.

Parameters: rig_file (config/rig_sim.yaml installed with the package when empty), width /
height (the model input size whose pitch an unset ``pitch_deg`` resolves to; 160 x 128).
"""
from __future__ import annotations

import sys

from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node

from multicam_drive.core.rig import RigError, load_rig
from multicam_drive.drive_nodes.common import declare_params, run_node
from multicam_drive.drive_nodes.params import RIG_TF, help_text
from multicam_drive.drive_nodes.tf2 import NOT_IMPORTABLE, tf2_ros
from multicam_drive.msg_bridges.camera_info import extrinsics_to_transform
from multicam_drive.msg_bridges.results import make_header
from multicam_drive.share import share_dir

MISSING_TF2 = (f'rig_tf: error: {NOT_IMPORTABLE}: no /tf_static publisher; perception and '
               'indicator_fusion read the same rig from rig_file instead')


class RigTf(Node):
    def __init__(self):
        super().__init__('rig_tf')
        p = declare_params(self, RIG_TF)
        path = p.rig_file or str(share_dir('config') / 'rig_sim.yaml')
        width, height = p.width, p.height
        try:
            rig = load_rig(path)
        except RigError as exc:
            raise InvalidParameterValueException('rig_file', path, str(exc)) from None
        now = self.get_clock().now().nanoseconds
        msgs = [extrinsics_to_transform(parent, child, t, q, make_header(now))
                for parent, child, t, q in rig.static_transforms(width, height)]
        self.broadcaster = tf2_ros.StaticTransformBroadcaster(self)
        self.broadcaster.sendTransform(msgs)
        self.get_logger().info(f'/tf_static: {rig.describe()}')


def main(args=None):
    if tf2_ros is None:
        argv = sys.argv[1:] if args is None else args
        if {'-h', '--help'} & set(argv):
            print(__doc__)
            raise SystemExit(0)
        print(MISSING_TF2, file=sys.stderr)
        raise SystemExit(2)
    run_node(RigTf, args, help_text=help_text(__doc__, RIG_TF))


if __name__ == '__main__':
    main()
