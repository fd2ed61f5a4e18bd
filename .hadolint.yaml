# hadolint configuration, used by `./quad test` (hadolint --config .hadolint.yaml Dockerfile).
ignored:
  # DL3008 "Pin versions in apt-get install": the apt versions in ros:jazzy-ros-base move with
  # every Ubuntu 24.04 / ROS snapshot and cannot be looked up from this (offline) build
  # environment; the image is pinned by its base tag, and the pip-side deps are pinned exactly
  # (requirements/docker.txt).
  - DL3008
failure-threshold: info
