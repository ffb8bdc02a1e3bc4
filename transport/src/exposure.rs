//! Whether a robot's control may be reached from the network: the rule
//! every process that takes commands applies before it listens
//! (docs/decisions.md, "Fail closed on a network").
//!
//! OpenIGTLink (the library, PLUS, 3D Slicer) authenticates nobody, and
//! DDS Security does not yet interoperate with a ROS 2 user's peers, so a
//! port or a domain that takes commands stays on this host unless the
//! operator says, by name, that they accept an unauthenticated network.

use std::net::IpAddr;

/// Why a command port or topic was refused on the network.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExposureError {
    /// OpenIGTLink control on an address other hosts reach, without TLS.
    #[error(
        "{flag} {bind} with {control}: the navigation's port would take commands from the network, and OpenIGTLink authenticates nobody (TLS with client certificates is not built yet). Bind it to loopback and reach it through a tunnel, or give --insecure-network to accept an unauthenticated network"
    )]
    IgtlControl {
        /// The flag that gave the address (`--bind`).
        flag: &'static str,
        /// The address.
        bind: IpAddr,
        /// The flag that turned control on.
        control: &'static str,
    },
    /// ROS 2 control with DDS on the network.
    #[error(
        "{network} with {control}: every host on the DDS domain could send targets and commands, and DDS Security does not yet interoperate with a ROS 2 user's peers (docs/decisions.md, \"Fail closed on a network\"). The ROS view may go on the network without {control}"
    )]
    RosControl {
        /// The flag that put DDS on the network.
        network: &'static str,
        /// The flag that turned control on.
        control: &'static str,
    },
}

/// Where a port that takes commands listens: on this host only, or on the
/// network by the operator's word.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Exposure {
    /// Loopback: only this host reaches it.
    ThisHost,
    /// Other hosts reach it, unauthenticated: `--insecure-network` given.
    InsecureNetwork,
}

/// The rule for an OpenIGTLink port bound to `bind` that takes commands
/// (`control`): loopback always; anything else only with
/// `insecure_network`. Flag names are the caller's, for its message.
pub fn igtl_control(
    bind: IpAddr,
    insecure_network: bool,
    (bind_flag, control_flag): (&'static str, &'static str),
) -> Result<Exposure, ExposureError> {
    if bind.is_loopback() {
        Ok(Exposure::ThisHost)
    } else if insecure_network {
        Ok(Exposure::InsecureNetwork)
    } else {
        Err(ExposureError::IgtlControl {
            flag: bind_flag,
            bind,
            control: control_flag,
        })
    }
}

/// The rule for ROS 2 control: never with DDS on the network.
pub fn ros_control(
    network: bool,
    control: bool,
    (network_flag, control_flag): (&'static str, &'static str),
) -> Result<(), ExposureError> {
    if network && control {
        return Err(ExposureError::RosControl {
            network: network_flag,
            control: control_flag,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::{Ipv4Addr, Ipv6Addr};

    const FLAGS: (&str, &str) = ("--bind", "--igtl-control");

    #[test]
    fn control_stays_on_this_host_unless_an_insecure_network_is_asked_for() {
        for local in [
            IpAddr::V4(Ipv4Addr::LOCALHOST),
            IpAddr::V6(Ipv6Addr::LOCALHOST),
        ] {
            assert_eq!(igtl_control(local, false, FLAGS), Ok(Exposure::ThisHost));
        }
        for exposed in [
            IpAddr::V4(Ipv4Addr::UNSPECIFIED),
            IpAddr::V4(Ipv4Addr::new(10, 77, 0, 1)),
            IpAddr::V6(Ipv6Addr::UNSPECIFIED),
        ] {
            let refused = igtl_control(exposed, false, FLAGS).unwrap_err().to_string();
            assert!(
                refused.starts_with(&format!("--bind {exposed} with --igtl-control"))
                    && refused.contains("--insecure-network"),
                "{refused}"
            );
            assert_eq!(
                igtl_control(exposed, true, FLAGS),
                Ok(Exposure::InsecureNetwork)
            );
        }
    }

    #[test]
    fn ros_control_never_goes_on_the_network() {
        let flags = ("--ros2-network", "--ros2-control");
        assert!(ros_control(false, true, flags).is_ok());
        assert!(ros_control(true, false, flags).is_ok());
        let refused = ros_control(true, true, flags).unwrap_err().to_string();
        assert!(
            refused.starts_with("--ros2-network with --ros2-control"),
            "{refused}"
        );
    }
}
