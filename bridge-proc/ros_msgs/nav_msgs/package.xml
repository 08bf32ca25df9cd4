<?xml version="1.0"?>
<package format="2">
  <name>nav_msgs</name>
  <version>0.0.0</version>
  <description>The subset of ROS 1's nav_msgs definitions the robot bridge uses, copied verbatim so that their MD5 sums match.</description>
  <maintainer email="none@example.com">maneuvernet</maintainer>
  <license>BSD</license>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
</package>
