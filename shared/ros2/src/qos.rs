//! The QoS of one ROS 2 topic, as a manifest or a source spec names it.
//!
//! ROS 2's default profile (`rmw_qos_profile_default`) is reliable, keep the last 10,
//! volatile, which is [`TopicQos::default`]. A best-effort subscriber matches reliable and
//! best-effort publishers; a reliable one only reliable publishers.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    /// Lost samples are sent again (until the history's depth overwrites them).
    #[default]
    Reliable,
    /// Samples may be lost; nothing is sent again.
    BestEffort,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Durability {
    /// Only what is published while a subscriber exists reaches it.
    #[default]
    Volatile,
    /// A late subscriber gets the last `depth` samples.
    TransientLocal,
}

/// How many samples a writer or reader keeps: the last N, or all of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Depth {
    Last(u32),
    All,
}

impl Default for Depth {
    fn default() -> Self {
        Depth::Last(10)
    }
}

impl std::str::FromStr for Depth {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "all" {
            return Ok(Depth::All);
        }
        match s.parse::<u32>() {
            Ok(n) if n > 0 => Ok(Depth::Last(n)),
            _ => Err(format!(
                "depth `{s}`: a number of samples (1 or more) or `all`"
            )),
        }
    }
}

impl std::fmt::Display for Depth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Depth::Last(n) => write!(f, "{n}"),
            Depth::All => f.write_str("all"),
        }
    }
}

impl Serialize for Depth {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Depth::Last(n) => s.serialize_u32(*n),
            Depth::All => s.serialize_str("all"),
        }
    }
}

impl<'de> Deserialize<'de> for Depth {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            N(i64),
            S(String),
        }
        let text = match Repr::deserialize(d)? {
            Repr::N(n) => n.to_string(),
            Repr::S(s) => s,
        };
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl std::str::FromStr for Reliability {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "reliable" => Ok(Reliability::Reliable),
            "best_effort" => Ok(Reliability::BestEffort),
            other => Err(format!(
                "reliability `{other}`: `reliable` or `best_effort`"
            )),
        }
    }
}

impl std::str::FromStr for Durability {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "volatile" => Ok(Durability::Volatile),
            "transient_local" => Ok(Durability::TransientLocal),
            other => Err(format!(
                "durability `{other}`: `volatile` or `transient_local`"
            )),
        }
    }
}

/// The QoS of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TopicQos {
    pub reliability: Reliability,
    pub depth: Depth,
    pub durability: Durability,
}

impl TopicQos {
    /// ROS 2's sensor-data profile: best effort, keep the last 5, volatile.
    pub const SENSOR_DATA: TopicQos = TopicQos {
        reliability: Reliability::BestEffort,
        depth: Depth::Last(5),
        durability: Durability::Volatile,
    };
}

impl std::fmt::Display for TopicQos {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = match self.reliability {
            Reliability::Reliable => "reliable",
            Reliability::BestEffort => "best_effort",
        };
        let d = match self.durability {
            Durability::Volatile => "volatile",
            Durability::TransientLocal => "transient_local",
        };
        write!(f, "{r}, depth {}, {d}", self.depth)
    }
}

#[cfg(feature = "ros2")]
impl From<TopicQos> for ros2_client::QosProfile {
    fn from(q: TopicQos) -> Self {
        use ros2_client::qos::{self, History, WhenFull};
        let p = ros2_client::QosProfile::publisher_default();
        let p = match q.reliability {
            // Never block the publishing thread on a slow reader: the history's depth is the
            // buffer, and the oldest unacknowledged sample gives way (keep-last).
            Reliability::Reliable => p.reliability_reliable(WhenFull::Fail),
            Reliability::BestEffort => p.reliability_best_effort(),
        };
        let p = match q.depth {
            Depth::Last(n) => p.history(History::KeepLast { depth: n as usize }),
            Depth::All => p.history(History::KeepAll),
        };
        p.durability(match q.durability {
            Durability::Volatile => qos::Durability::Volatile,
            Durability::TransientLocal => qos::Durability::TransientLocal,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names_and_depths() {
        assert_eq!("best_effort".parse(), Ok(Reliability::BestEffort));
        assert!("besteffort".parse::<Reliability>().is_err());
        assert_eq!("all".parse(), Ok(Depth::All));
        assert_eq!("7".parse(), Ok(Depth::Last(7)));
        assert!("0".parse::<Depth>().is_err());
        assert!("-1".parse::<Depth>().is_err());
        assert_eq!("transient_local".parse(), Ok(Durability::TransientLocal));
        assert_eq!(
            TopicQos::default().to_string(),
            "reliable, depth 10, volatile"
        );
    }
}
