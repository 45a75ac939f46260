# rosdep keys of dcnlp_planner's Python libraries that no distribution packages.
# Register once, then `rosdep install --from-paths src --ignore-src -y` resolves them:
#   echo "yaml file://$PWD/rosdep.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-dcnlp.list
#   rosdep update
python3-casadi-pip:
  debian:
    pip:
      packages: [casadi]
  ubuntu:
    pip:
      packages: [casadi]
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-mujoco-pip:
  debian:
    pip:
      packages: [mujoco]
  ubuntu:
    pip:
      packages: [mujoco]
python3-dask-distributed-pip:
  debian:
    pip:
      packages: [dask, distributed]
  ubuntu:
    pip:
      packages: [dask, distributed]
