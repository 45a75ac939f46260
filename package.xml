<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dcnlp_planner</name>
  <version>0.1.0</version>
  <description>
    Least-energy interception of a falling ball with a three-link arm, planned as a
    direct-collocation NLP (CasADi + IPOPT, warm-started), with sphere obstacles, a
    JointTrajectory and a torque stream as outputs, and MCAP recording and replay.
  </description>
  <maintainer email="maintainers@users.noreply.dcnlpplanner.example">dcnlp_planner maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every ROS package the code imports (test/test_packaging.py checks the list). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- The launch file. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Python libraries. numpy and yaml have system keys; casadi, mcap and mujoco are not packaged
       for Ubuntu, so they are pip keys, defined in rosdep.yaml beside this file (the README
       says how to register it with rosdep). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-casadi-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <!-- The simulated cell (sim_cell, dcnlp catch-bench): MuJoCo, also a pip key. -->
  <exec_depend>python3-mujoco-pip</exec_depend>
  <!-- dcnlp map: Dask runs the grid on a LocalCluster or an existing cluster. -->
  <exec_depend>python3-dask-distributed-pip</exec_depend>
  <!-- Draws the arm from joint_states with urdf/dcnlp_arm.urdf (launch/sim_cell.launch.py). -->
  <exec_depend>robot_state_publisher</exec_depend>
  <!-- Figures of the dcnlp tools (solve and sweep with their plot option). -->
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
