#!/usr/bin/env bash
# Installs every system (Debian) and Python package the project's features and interop tests
# need. Idempotent: packages already present are left alone. Needs root or sudo for apt.
# The default build needs none of the apt packages; `cargo build --workspace --all-features`
# (the robot build) does.
set -euo pipefail

# Debian packages, one group per feature or test that needs them.
APT_PACKAGES=(
    pkg-config
    # ros2 (tests/tests/ros2.rs): `ip netns`, a network namespace of loopback alone for DDS.
    iproute2
)

# Python packages for the interop tests (official iceoryx2 client, ROS 2 MCAP writers) and
# the peer scripts.
PIP_PACKAGES=(
    "iceoryx2==0.10.0"
    mcap
    mcap-ros2-support
    lz4
    zstandard
    numpy
    # ros2 (tests/tests/ros2.rs): Eclipse Cyclone DDS, the DDS under rmw_cyclonedds_cpp, as
    # an independent ROS 2 peer (the wheel bundles its C library).
    "cyclonedds==11.0.1"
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
