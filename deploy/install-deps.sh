#!/usr/bin/env bash
# Installs every system (Debian) and Python package the project's features and interop tests
# need. Idempotent: packages already present are left alone. Needs root or sudo for apt.
# The default build needs none of the apt packages; `cargo build --workspace --all-features`
# (the robot build) does.
set -euo pipefail

# Debian packages, one group per feature or test that needs them.
APT_PACKAGES=(
    pkg-config
    # Features `zenoh` and `ros2`: network namespaces (`ip netns`): the two-host test (a veth
    # pair, its own /dev/shm) and the ROS 2 test's loopback-only namespace for DDS.
    iproute2
    util-linux
    # freenect: the Kinect v1 source links libfreenect; its tests replay dumps through
    # libfreenect-bin's fakenect player.
    libfreenect-dev
    libfreenect-bin
    # rosbag-sqlite: ROS 2 bags in sqlite3 storage (rusqlite against the system SQLite).
    libsqlite3-dev
)

# Python packages for the interop tests (official iceoryx2 and Zenoh clients, ROS 2 MCAP
# writers, the independent ROS 1 / ROS 2 bag writer rosbags, a WebSocket client) and the
# peer scripts.
PIP_PACKAGES=(
    "iceoryx2==0.10.0"
    mcap
    mcap-ros2-support
    rosbags
    lz4
    zstandard
    numpy
    # Feature `zenoh`: the official Zenoh client (examples/python/zenoh_detections.py, the
    # two-host test), the same release line as the zenoh crate.
    "eclipse-zenoh==1.10.2"
    # Feature `foxglove`: the WebSocket client of the Foxglove server test.
    websocket-client
    # ros2 (tests/tests/ros2.rs): Eclipse Cyclone DDS, the DDS under rmw_cyclonedds_cpp, as
    # an independent ROS 2 peer (the wheel bundles its C library).
    "cyclonedds==11.0.1"
    pillow    # examples/python/publish_depth.py reads 16-bit PNG
)

missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if ((${#missing[@]})); then
    sudo=()
    [ "$(id -u)" -eq 0 ] || sudo=(sudo)
    "${sudo[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore "${PIP_PACKAGES[@]}"
