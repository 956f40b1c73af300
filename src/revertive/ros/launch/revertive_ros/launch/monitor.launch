<!-- revertive's anomaly monitor on a ROS 1 graph.
     roslaunch revertive_ros monitor.launch library:=/path/to/library mapping:=baxter_tag_multimodal
     Every option of `revertive ros monitor` is a private parameter of the node (defaults there). -->
<launch>
  <arg name="library"/>
  <arg name="mapping" default="baxter_tag_multimodal"/>
  <arg name="namespace" default="/revertive"/>
  <arg name="debounce" default="1"/>
  <arg name="warmup" default="0"/>
  <arg name="max_dropouts" default="5"/>
  <arg name="expected_hz" default="0.0"/>
  <arg name="stall_after" default="0.0"/>
  <arg name="error_after" default="1.0"/>
  <arg name="diagnostics_hz" default="5.0"/>
  <node name="revertive_monitor" pkg="revertive_ros" type="monitor" output="screen" required="true">
    <param name="library" value="$(arg library)"/>
    <param name="mapping" value="$(arg mapping)"/>
    <param name="namespace" value="$(arg namespace)"/>
    <param name="debounce" value="$(arg debounce)"/>
    <param name="warmup" value="$(arg warmup)"/>
    <param name="max_dropouts" value="$(arg max_dropouts)"/>
    <param name="expected_hz" value="$(arg expected_hz)"/>
    <param name="stall_after" value="$(arg stall_after)"/>
    <param name="error_after" value="$(arg error_after)"/>
    <param name="diagnostics_hz" value="$(arg diagnostics_hz)"/>
  </node>
</launch>
