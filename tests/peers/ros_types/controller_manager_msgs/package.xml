<?xml version="1.0"?>
<package format="3">
  <name>controller_manager_msgs</name>
  <version>0.0.0</version>
  <description>The controller manager's services, Jazzy layout, for Tandem's test peer only.</description>
  <maintainer email="tandem@localhost">Tandem</maintainer>
  <license>Apache-2.0</license>
  <depend>builtin_interfaces</depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
</package>
