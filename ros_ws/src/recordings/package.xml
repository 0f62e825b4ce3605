<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>recordings</name>
  <version>0.1.0</version>
  <description>Teleoperation recordings (MCAP): the reader, automatic labels, and conversion into the demonstration data set format</description>
  <maintainer email="dev@sil.invalid">SIL developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sil_common</exec_depend>
  <exec_depend>dsp_primitives</exec_depend>
  <exec_depend>perception</exec_depend>
  <exec_depend>sil_tools</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
