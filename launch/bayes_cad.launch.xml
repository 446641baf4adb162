<?xml version="1.0"?>
<!-- ros2 launch bayes_cad_ros bayes_cad.launch.xml [params_file:=...] [namespace:=...] [scene_file:=...]
     Starts bayes_cad_node with the installed parameter file; every topic and service name is relative,
     so a namespace (or remapping) puts one calibration cell beside another. -->
<launch>
  <arg name="params_file" default="$(find-pkg-share bayes_cad_ros)/config/bayes_cad.yaml"
       description="node parameters (YAML, ros__parameters)"/>
  <arg name="namespace" default="" description="namespace of the node"/>
  <arg name="scene_file" default="config/scenes/paper_calibration.yaml"
       description="scene YAML (relative paths are searched in the package share)"/>
  <node pkg="bayes_cad_ros" exec="bayes_cad_node" name="bayes_cad_node" namespace="$(var namespace)" output="screen">
    <param from="$(var params_file)"/>
    <param name="scene_file" value="$(var scene_file)"/>
  </node>
</launch>
