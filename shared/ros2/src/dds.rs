//! The DDS side (feature `ros2`): one participant per process through `ros2-client` (RustDDS),
//! with ROS 2's naming (`rt/<topic>`, `<pkg>::msg::dds_::<Type>_`) and CDR.

use crate::Ros2Error;
use crate::discovery::Discovery;
use crate::msgs::TypeName;
use crate::qos::TopicQos;
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile};
use serde::Serialize;

pub use ros2_client::dds::rustdds::mio1;
pub use ros2_client::{Publisher, Subscription};

fn dds_err(what: &str, e: impl std::fmt::Display) -> Ros2Error {
    Ros2Error::Dds(format!("{what}: {e}"))
}

/// A ROS 2 node on the DDS domain of [`Discovery`].
pub struct Ros2Node {
    // Dropped after the node: the participant's threads end with the context.
    node: Node,
    _context: Context,
    discovery: Discovery,
}

impl Ros2Node {
    /// Joins the domain and creates the node `/<name>`. No rosout and no parameter services:
    /// the node publishes and subscribes, nothing else.
    pub fn open(name: &str, discovery: Discovery) -> Result<Ros2Node, Ros2Error> {
        let mut builder = DomainParticipantBuilder::new(discovery.domain_id);
        if discovery.localhost_only {
            builder = builder.with_only_networks([std::net::Ipv4Addr::LOCALHOST]);
        }
        let participant = builder
            .build()
            .map_err(|e| dds_err("DDS participant", format!("{e:?}")))?;
        let context = Context::from_domain_participant(participant)
            .map_err(|e| dds_err("ROS 2 context", e))?;
        let node_name = NodeName::new("/", name).map_err(|e| dds_err("node name", e))?;
        let node = context
            .new_node(
                node_name,
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(|e| dds_err("ROS 2 node", format!("{e:?}")))?;
        tracing::info!(
            domain = discovery.domain_id,
            localhost_only = discovery.localhost_only,
            "ROS 2 node /{name} on DDS"
        );
        Ok(Ros2Node {
            node,
            _context: context,
            discovery,
        })
    }

    pub fn discovery(&self) -> Discovery {
        self.discovery
    }

    fn topic(
        &mut self,
        topic: &str,
        ty: TypeName,
        qos: &QosProfile,
    ) -> Result<ros2_client::dds::rustdds::Topic, Ros2Error> {
        let name = Name::parse(topic).map_err(|e| dds_err(&format!("topic `{topic}`"), e))?;
        self.node
            .create_topic(&name, MessageTypeName::new(ty.0, ty.1), qos)
            .map_err(|e| dds_err(&format!("topic {topic}"), e))
    }

    /// A publisher of `ty` messages on `topic` (a ROS 2 name, `/depthflow/detections`).
    pub fn publisher<M: Serialize>(
        &mut self,
        topic: &str,
        ty: TypeName,
        qos: TopicQos,
    ) -> Result<Publisher<M>, Ros2Error> {
        let qos: QosProfile = qos.into();
        let t = self.topic(topic, ty, &qos)?;
        self.node
            .create_publisher(&t, Some(qos))
            .map_err(|e| dds_err(&format!("publisher on {topic}"), e))
    }

    /// A subscription to `ty` messages on `topic`.
    pub fn subscription<M: 'static>(
        &mut self,
        topic: &str,
        ty: TypeName,
        qos: TopicQos,
    ) -> Result<Subscription<M>, Ros2Error> {
        let qos: QosProfile = qos.into();
        let t = self.topic(topic, ty, &qos)?;
        self.node
            .create_subscription(&t, Some(qos))
            .map_err(|e| dds_err(&format!("subscription to {topic}"), e))
    }
}
