"""route_command: the route map around the robot -> a route command (MapNet).

Subscribes (relative names):
  route_map   sensor_msgs/Image, one channel (mono8 / 8UC1 / mono16 ...), 50x50, values
              0/255 or 0/1; pixels > threshold are route
Publishes:
  command       sensor_msgs/JointState  argmax of MapNet (turn_left | go_forward | turn_right)
                with its probability as the confidence, with the map's header
  /diagnostics  diagnostic_msgs/DiagnosticArray
Parameters (multicam_drive.drive_nodes.params.ROUTE_COMMAND): model (default
  models/weights/mapnet.onnx), threads (1), runtime (auto), threshold (0; may change while running).

A missing or unloadable model file: one error line naming the file, exit status 2. Bad maps
are skipped with one throttled log line per kind of fault.
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from multicam_drive.core.diagnostics import ERROR, OK, Status, age_text, timing_values
from multicam_drive.drive_nodes.common import FaultLog, declare_params, run_node
from multicam_drive.drive_nodes.diagnostics import Updater
from multicam_drive.drive_nodes.params import ROUTE_COMMAND, help_text
from multicam_drive.drive_nodes.qos import COMMAND_QOS
from multicam_drive.drive_nodes.transport import ReceiveCount
from multicam_drive.models.errors import ModelFileError
from multicam_drive.models.runtime import COMMANDS, CommandRuntime
from multicam_drive.msg_bridges.results import command_to_msg
from multicam_drive.msg_bridges.state import msg_to_route_map

NS = 1_000_000_000


class RouteCommand(Node):
    def __init__(self):
        super().__init__('route_command')
        self.p = declare_params(self, ROUTE_COMMAND)
        self.runtime = CommandRuntime(self.p.model or None, self.p.threads, self.p.runtime)
        self.get_logger().info(f'{self.runtime.path} on {self.runtime.runtime}'
                               + (' (auto)' if self.p.runtime == 'auto' else ''))
        self.faults = FaultLog(self)
        self.sent = 0
        self.last_rx: int | None = None
        self.infer_ms: deque[float] = deque(maxlen=200)
        self.pub = self.create_publisher(JointState, 'command', COMMAND_QOS)
        self.maps_in = ReceiveCount(self, Image, 'route_map', self.on_map, COMMAND_QOS)
        self.diagnostics = Updater(self, self.health, faults=self.faults)

    def on_map(self, msg: Image) -> None:
        route = self.faults.guard(msg_to_route_map, msg, self.runtime.size, self.p.threshold)
        if route is None:
            return
        t0 = time.perf_counter()
        probs = self.runtime.infer(route)[0]
        self.infer_ms.append((time.perf_counter() - t0) * 1e3)
        k = int(np.argmax(probs))
        self.pub.publish(command_to_msg(COMMANDS[k], float(probs[k]), msg.header))
        self.sent += 1
        self.last_rx = self.get_clock().now().nanoseconds

    def health(self) -> Status:
        now = self.get_clock().now().nanoseconds
        age = None if self.last_rx is None else (now - self.last_rx) / NS
        level, text = ((ERROR, 'no route maps') if age is None
                       else (OK, 'publishing route commands'))
        return Status(level, text, {
            'model': str(self.runtime.path), 'runtime': self.runtime.runtime,
            'commands_sent': self.sent, **self.maps_in.values('maps'),
            **timing_values(self.infer_ms, stats=('mean',)), 'last_map_age_s': age_text(age)})


def main(args=None):
    run_node(RouteCommand, args,
             help_text=help_text(__doc__, ROUTE_COMMAND), fatal=(ModelFileError,))


if __name__ == '__main__':
    main()
