<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>multicam_drive</name>
  <version>0.1.0</version>
  <description>
    Robot navigation from three cameras: per-column bottom-pixel free space, intersection
    detection, learned steering, a route-map command network, interpretable navigation
    indicators and a rule-based controller (Zhu et al., IROS 2020), with a MuJoCo stand-in
    simulator, training, ONNX Runtime inference and the baselines it is compared with.
  </description>
  <maintainer email="maintainers@multicam-drive.invalid">multicam_drive maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every import of the installed package, as rosdep keys (rosdistro rosdep/python.yaml;
       the -pip keys install from PyPI). The nodes: rclpy, the message packages, numpy, OpenCV,
       ONNX Runtime, tf2_ros (the rig's static transforms, where a ROS install has it);
       graph / up / launch: PyYAML, ament_index_python, launch, launch_ros;
       bags: rosbags (+ ruamel.yaml, read directly); simulator: MuJoCo; the CLI's progress,
       plots and video: tqdm, matplotlib, imageio. torch and onnx (training, export) are
       needed by the tests only: no runtime node imports them (onnx has no rosdep key:
       requirements.txt). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-mujoco-pip</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-imageio</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-torch</test_depend>
  <test_depend>python3-ruff-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
