# ocm on a full ROS 2 Jazzy install (ros2cli, launch, tf2, ...), for machines with Docker.
#
#   docker build -t ocm -f docker/Dockerfile .
#   docker run --rm -it ocm ros2 run ocm_learner reward_node
#
# The workspace is the same as the pip install's: only the toolchain differs (the ROS
# packages come from the distribution, pybullet/torch/gymnasium from pip).
FROM ros:jazzy-ros-base

ENV DEBIAN_FRONTEND=noninteractive \
    PIP_BREAK_SYSTEM_PACKAGES=1 \
    PIP_NO_CACHE_DIR=1 \
    MPLBACKEND=Agg \
    RMW_IMPLEMENTATION=rmw_fastrtps_cpp \
    ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT \
    FASTRTPS_DEFAULT_PROFILES_FILE=/ocm/ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml \
    FASTDDS_DEFAULT_PROFILES_FILE=/ocm/ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip python3-numpy python3-yaml python3-scipy python3-matplotlib \
        python3-pytest python3-colcon-common-extensions \
        ros-jazzy-rosidl-default-generators ros-jazzy-geometry-msgs \
        ros-jazzy-sensor-msgs ros-jazzy-std-msgs \
    && rm -rf /var/lib/apt/lists/*

# Learning and physics stack from pip (CPU torch), pinned like requirements/requirements.txt.
RUN pip3 install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip3 install pybullet==3.2.7 gymnasium==1.4.0 tensorboard==2.22.0 tqdm==4.70.1 \
        stable-baselines3==2.9.2 sb3-contrib==2.9.2 example-robot-data==6.0.0 \
        pytest-timeout==2.4.0 ruff==0.17.7

WORKDIR /ocm
COPY . /ocm
RUN . /opt/ros/jazzy/setup.sh \
    && cd ros2_ws \
    && colcon build --symlink-install --cmake-args -DBUILD_TESTING=OFF

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash"]
