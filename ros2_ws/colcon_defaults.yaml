# `colcon build` run from ros2_ws/ finds the packages in ../src; build/, install/ and log/ stay here.
build:
  base-paths: [../src]
  symlink-install: true
test:
  base-paths: [../src]
  return-code-on-test-failure: true
