<?xml version="1.0"?>
<!-- A minimal ROS 1 package so roslaunch can start revertive's nodes: put the folder holding this
     file on ROS_PACKAGE_PATH (revertive.ros.launch_path() prints it). -->
<package format="2">
  <name>revertive_ros</name>
  <version>0.1.0</version>
  <description>Launch files for revertive's ROS nodes (the code is the revertive Python package).</description>
  <maintainer email="revertive@example.org">revertive</maintainer>
  <license>BSD-3-Clause</license>
  <exec_depend>rospy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
</package>
