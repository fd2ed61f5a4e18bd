# Quadrotor SMC suite on a full ROS 2 Jazzy install (Ubuntu 24.04, Python 3.12; amd64 and arm64).
#   docker build -t quad-smc .
#   docker run --rm -it quad-smc     # flies the demo scenario through the node suite
#   docker run --rm -it quad-smc ros2 run quad_tools quad sim paper_helix --out /tmp/paper_helix
FROM ros:jazzy-ros-base-noble

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

ENV DEBIAN_FRONTEND=noninteractive \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1

WORKDIR /ws

# apt dependencies: what the package.xml files declare (rosdep), plus python3-pip and the apt
# builds of the pip-only packages' dependencies (lxml, lz4, zstandard), so that pip never has to
# replace a Debian-owned module. numpy comes from apt (1.26.4 on Ubuntu 24.04).
COPY src/quad_core/package.xml src/quad_core/package.xml
COPY src/quad_sim/package.xml src/quad_sim/package.xml
COPY src/quad_smc/package.xml src/quad_smc/package.xml
COPY src/quad_mocap_bridge/package.xml src/quad_mocap_bridge/package.xml
COPY src/quad_tools/package.xml src/quad_tools/package.xml
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        python3-pip python3-lxml python3-lz4 python3-zstandard \
    && rosdep update --rosdistro "$ROS_DISTRO" \
    && rosdep install --from-paths src --ignore-src -y --rosdistro "$ROS_DISTRO" \
    && rm -rf /var/lib/apt/lists/*

# pip-only dependencies, pinned exactly (numba 0.61.2, mcap, mcap-ros2-support, pymavlink, ...).
COPY requirements/docker.txt requirements/docker.txt
RUN pip install --no-cache-dir --break-system-packages -r requirements/docker.txt

# numba's cache: in one folder every user of the image can read and write, compiled for a
# generic CPU of the architecture, so that the kernels compiled at build time load on any host
# (numba keys its cache by the CPU it compiled for).
ENV QUAD_CONFIG_DIR=/ws/config \
    MPLBACKEND=Agg \
    NUMBA_CACHE_DIR=/ws/numba_cache \
    NUMBA_CPU_NAME=generic

# The workspace. colcon runs from /ws (not ros2_ws/) so that ros2_ws/colcon_defaults.yaml, which
# asks for a symlink install for development, is not read: the image gets a plain install. Then
# every numba kernel the nodes, the runner and the benches use is compiled into the cache, as
# ./quad setup does, so that `docker run` flies at once.
COPY . /ws
RUN . "/opt/ros/$ROS_DISTRO/setup.bash" \
    && colcon --log-base ros2_ws/log build --base-paths src \
        --build-base ros2_ws/build --install-base ros2_ws/install \
    && rm -rf ros2_ws/build ros2_ws/log \
    && . ros2_ws/install/setup.bash \
    && python3 -m quad_tools.precompile \
    && chmod -R a+rwX "$NUMBA_CACHE_DIR"

ENTRYPOINT ["/bin/bash", "-c", "source \"/opt/ros/$ROS_DISTRO/setup.bash\" && source /ws/ros2_ws/install/setup.bash && exec \"$@\"", "--"]
CMD ["ros2", "launch", "quad_tools", "fly.launch.py", "scenario:=demo", "bag:=/tmp/demo_bag"]
