//! Whether a robot's control may be reached from the network: the rule
//! every process that takes commands applies before it listens
//! (docs/decisions/0145-fail-closed-on-a-network.md).
//!
//! OpenIGTLink (the library, PLUS, 3D Slicer) authenticates nobody, so a
//! port that takes commands stays on this host unless it speaks TLS 1.3
//! with client certificates (only an operator's commands), or the operator
//! says, by name, that they accept an unauthenticated network. DDS Security
//! does not yet interoperate with a ROS 2 user's peers, so ROS 2 control
//! never goes on the network.

use std::net::IpAddr;

/// Why a command port or topic was refused on the network.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExposureError {
    /// OpenIGTLink control on an address other hosts reach, without TLS.
    #[error(
        "{flag} {bind} with {control}: the navigation's port would take commands from the network, and OpenIGTLink authenticates nobody. Give {tls}-cert, {tls}-key and {tls}-client-ca (TLS 1.3 with client certificates: only an operator's commands; `guidance certs` makes them), or bind it to loopback, or give --insecure-network to accept an unauthenticated network"
    )]
    IgtlControl {
        /// The flag that gave the address (`--bind`).
        flag: &'static str,
        /// The address.
        bind: IpAddr,
        /// The flag that turned control on.
        control: &'static str,
        /// The TLS flags' common start (`--tls`, `--igtl-tls`).
        tls: &'static str,
    },
    /// ROS 2 control with DDS on the network.
    #[error(
        "{network} with {control}: every host on the DDS domain could send targets and commands, and DDS Security does not yet interoperate with a ROS 2 user's peers (docs/decisions/0145-fail-closed-on-a-network.md). The ROS view may go on the network without {control}"
    )]
    RosControl {
        /// The flag that put DDS on the network.
        network: &'static str,
        /// The flag that turned control on.
        control: &'static str,
    },
}

/// Where a port that takes commands listens: on this host only, or on the
/// network by the operator's word (a figure of the bridge's, so defined
/// with its figures).
pub use shared_types::figures::Exposure;

/// The flags a process names in its refusal: the address's, control's,
/// and the TLS flags' common start.
#[derive(Debug, Clone, Copy)]
pub struct IgtlFlags {
    /// `--bind`.
    pub bind: &'static str,
    /// `--control`, `--igtl-control`.
    pub control: &'static str,
    /// `--tls`, `--igtl-tls`.
    pub tls: &'static str,
}

/// The rule for an OpenIGTLink port bound to `bind` that takes commands
/// (`control`): with `tls`, anywhere; without, loopback, or anything else
/// only with `insecure_network`.
pub fn igtl_control(
    bind: IpAddr,
    tls: bool,
    insecure_network: bool,
    flags: IgtlFlags,
) -> Result<Exposure, ExposureError> {
    if tls {
        Ok(Exposure::Authenticated)
    } else if bind.is_loopback() {
        Ok(Exposure::ThisHost)
    } else if insecure_network {
        Ok(Exposure::InsecureNetwork)
    } else {
        Err(ExposureError::IgtlControl {
            flag: flags.bind,
            bind,
            control: flags.control,
            tls: flags.tls,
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

    const FLAGS: IgtlFlags = IgtlFlags {
        bind: "--bind",
        control: "--igtl-control",
        tls: "--igtl-tls",
    };

    #[test]
    fn control_stays_on_this_host_unless_tls_or_an_insecure_network_is_asked_for() {
        for local in [
            IpAddr::V4(Ipv4Addr::LOCALHOST),
            IpAddr::V6(Ipv6Addr::LOCALHOST),
        ] {
            assert_eq!(
                igtl_control(local, false, false, FLAGS),
                Ok(Exposure::ThisHost)
            );
            assert_eq!(
                igtl_control(local, true, false, FLAGS),
                Ok(Exposure::Authenticated)
            );
        }
        for exposed in [
            IpAddr::V4(Ipv4Addr::UNSPECIFIED),
            IpAddr::V4(Ipv4Addr::new(10, 77, 0, 1)),
            IpAddr::V6(Ipv6Addr::UNSPECIFIED),
        ] {
            let refused = igtl_control(exposed, false, false, FLAGS)
                .unwrap_err()
                .to_string();
            assert!(
                refused.starts_with(&format!("--bind {exposed} with --igtl-control"))
                    && refused.contains("--igtl-tls-client-ca")
                    && refused.contains("--insecure-network"),
                "{refused}"
            );
            assert_eq!(
                igtl_control(exposed, false, true, FLAGS),
                Ok(Exposure::InsecureNetwork)
            );
            assert_eq!(
                igtl_control(exposed, true, false, FLAGS),
                Ok(Exposure::Authenticated)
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
