//! depthflow on ROS 2, without a ROS installation: the messages, their conversions from the
//! contract, the QoS of a topic, the discovery settings ROS 2 reads from the environment, and
//! (feature `ros2`) a DDS node through `ros2-client` over RustDDS.
//!
//! On the wire a ROS 2 topic `/a/b` is the DDS topic `rt/a/b`, a message type `pkg/msg/T` the
//! DDS type `pkg::msg::dds_::T_`, and a message plain little-endian CDR with its fields in
//! `.msg` order; any DDS that uses these names (Cyclone DDS under `rmw_cyclonedds_cpp`, Fast
//! DDS under `rmw_fastrtps_cpp`) talks to it. The bridge node (`services/ros2-bridge`) and
//! the `ros2:` source of the ingest stage both build on this crate; the crate knows no stage.
//!
//! Why `ros2-client`: it is the only ROS 2 client on crates.io that needs no ROS installation
//! (`r2r` and `rclrs` link a sourced ROS 2's C libraries), it is maintained with RustDDS by
//! the same company (releases track ROS 2 distributions up to Kilted and Lyrical), it gives
//! ROS 2's naming and the full QoS set (reliability, history, durability, deadline,
//! lifespan, liveliness), and it is pure Rust, so the robot build needs no system package.
//! Its cost is build time (RustDDS is the largest crate of the robot build), which is why it
//! sits behind the feature.

pub mod convert;
pub mod discovery;
pub mod msgs;
pub mod qos;

#[cfg(feature = "ros2")]
pub mod dds;

pub use discovery::Discovery;
pub use qos::{Depth, Durability, Reliability, TopicQos};

/// What went wrong on the ROS 2 side.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    #[error("{var}={value}: expected {reason}")]
    Env {
        var: String,
        value: String,
        reason: String,
    },
    #[error("{0}")]
    Dds(String),
}
