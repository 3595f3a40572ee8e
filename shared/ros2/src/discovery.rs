//! Where DDS looks for peers: the domain and the discovery range, from the environment ROS 2
//! itself reads, so depthflow joins the same graph as the ROS 2 nodes of that shell.

use crate::Ros2Error;

/// Highest domain id whose ports fit (the RTPS port mapping: 7400 + 250 * domain + ...).
pub const MAX_DOMAIN_ID: u16 = 232;

/// The DDS domain and how far discovery reaches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Discovery {
    pub domain_id: u16,
    /// Only this host: DDS uses the loopback interface alone (multicast, unicast locators
    /// and announcements), as ROS 2 does with `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`.
    pub localhost_only: bool,
}

impl Discovery {
    /// From `ROS_DOMAIN_ID` (default 0), `ROS_AUTOMATIC_DISCOVERY_RANGE` (Iron and later:
    /// `SUBNET` and `SYSTEM_DEFAULT` are every interface, `LOCALHOST` loopback only) and the
    /// older `ROS_LOCALHOST_ONLY=1`. A value these do not allow is an error naming it.
    pub fn from_env() -> Result<Discovery, Ros2Error> {
        Self::from_vars(|k| std::env::var(k).ok())
    }

    /// [`Discovery::from_env`] with the variables from `get`.
    pub fn from_vars(get: impl Fn(&str) -> Option<String>) -> Result<Discovery, Ros2Error> {
        let bad = |var: &str, value: &str, reason: &str| Ros2Error::Env {
            var: var.into(),
            value: value.into(),
            reason: reason.into(),
        };
        let domain_id = match get("ROS_DOMAIN_ID").filter(|v| !v.trim().is_empty()) {
            None => 0,
            Some(v) => v
                .trim()
                .parse::<u16>()
                .ok()
                .filter(|d| *d <= MAX_DOMAIN_ID)
                .ok_or_else(|| bad("ROS_DOMAIN_ID", &v, "a domain id 0-232"))?,
        };
        let mut localhost_only = match get("ROS_LOCALHOST_ONLY").as_deref().map(str::trim) {
            None | Some("") | Some("0") => false,
            Some("1") => true,
            Some(v) => return Err(bad("ROS_LOCALHOST_ONLY", v, "0 or 1")),
        };
        match get("ROS_AUTOMATIC_DISCOVERY_RANGE")
            .as_deref()
            .map(str::trim)
        {
            None | Some("") | Some("SYSTEM_DEFAULT") | Some("SUBNET") => {}
            Some("LOCALHOST") => localhost_only = true,
            Some(v) => {
                return Err(bad(
                    "ROS_AUTOMATIC_DISCOVERY_RANGE",
                    v,
                    "SUBNET, LOCALHOST or SYSTEM_DEFAULT (OFF is not supported)",
                ));
            }
        }
        Ok(Discovery {
            domain_id,
            localhost_only,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vars(pairs: &[(&str, &str)]) -> Result<Discovery, Ros2Error> {
        let pairs: Vec<(String, String)> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        Discovery::from_vars(|k| pairs.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone()))
    }

    #[test]
    fn reads_the_ros_environment() {
        assert_eq!(
            vars(&[]).unwrap(),
            Discovery {
                domain_id: 0,
                localhost_only: false
            }
        );
        let d = vars(&[("ROS_DOMAIN_ID", "42"), ("ROS_LOCALHOST_ONLY", "1")]).unwrap();
        assert_eq!((d.domain_id, d.localhost_only), (42, true));
        let d = vars(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")]).unwrap();
        assert!(d.localhost_only);
        for bad in [
            ("ROS_DOMAIN_ID", "233"),
            ("ROS_DOMAIN_ID", "x"),
            ("ROS_LOCALHOST_ONLY", "yes"),
            ("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF"),
            ("ROS_AUTOMATIC_DISCOVERY_RANGE", "localhost"),
        ] {
            let e = vars(&[bad]).unwrap_err().to_string();
            assert!(e.contains(bad.0) && e.contains(bad.1), "{e}");
        }
    }
}
