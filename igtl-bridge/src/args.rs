//! `igtl-bridge`'s own flags, typed where the launcher can build them
//! (`transport::command_line` writes their command line); the flags every
//! process shares are the supervisor's.

use std::net::{IpAddr, Ipv4Addr};
use std::path::PathBuf;

use workflow::Dialect;

/// What the bridge serves, where, and to whom.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct BridgeArgs {
    /// Calibration JSON (from `registration calibrate`): the robot base and exit angle.
    #[arg(long)]
    pub calibration: PathBuf,
    /// TCP port to listen on (OpenIGTLink's default is 18944; 0 picks a free
    /// one). With --control it carries the navigation's protocol only, from
    /// the first byte; the viewers' streams go to --viewer-port.
    #[arg(long, default_value_t = 18944)]
    pub port: u16,
    /// With --control, the port the viewers' streams (transforms and STATUS
    /// `NeedleBridge`) are served on (0 picks a free one).
    #[arg(long, default_value_t = 18945)]
    pub viewer_port: u16,
    /// Write the viewers' port actually listened on to this file (with --control).
    #[arg(long, value_name = "FILE")]
    pub viewer_port_file: Option<PathBuf>,
    /// Address to listen on. Loopback by default: anything else exposes the
    /// loop to the network, so it must be asked for.
    #[arg(long, default_value_t = IpAddr::V4(Ipv4Addr::LOCALHOST))]
    pub bind: IpAddr,
    /// With --control, accept a --bind that other hosts reach although
    /// OpenIGTLink authenticates nobody: anyone who can open the port can
    /// drive the robot. Refused without it (or TLS).
    #[arg(long, requires = "control", conflicts_with = "tls_cert")]
    pub insecure_network: bool,
    /// TLS 1.3 on the control port (or, without --control, the only one):
    /// this server certificate chain (PEM; `guidance certs` makes one).
    /// Every client then needs a certificate of --tls-client-ca; its
    /// subject's CN makes it an operator (`[security] operators`) or a
    /// viewer. Control may then listen on the network.
    #[arg(long, value_name = "PEM", requires_all = ["tls_key", "tls_client_ca"])]
    pub tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert (PEM, mode 600).
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// The CA (PEM) whose client certificates may connect.
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
    /// With --control and --tls-cert, the viewers' port speaks TLS too (a
    /// viewer then needs a certificate of the client CA). Without it the
    /// viewers' port is plaintext, and on the network only with a warning.
    #[arg(long, requires_all = ["control", "tls_cert"])]
    pub tls_viewers: bool,
    /// Most transforms per stream per second (viewers draw at about 60 Hz).
    #[arg(long, default_value_t = 60.0, conflicts_with = "every_sample")]
    pub rate: f64,
    /// Send a transform for every pose and setpoint (no rate limit).
    #[arg(long)]
    pub every_sample: bool,
    /// OpenIGTLink header version to send every client: 2 (metadata:
    /// SourceSeq, TransformStatus) or 1. Without it, as PLUS does: each
    /// client gets version 1 until it has sent a version-2 message (3D
    /// Slicer announces version 2 when it connects), then version 2.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=2))]
    pub header_version: Option<u16>,
    /// Let the navigation software drive the robot (the ProstateBRP
    /// workflow, and POINT lists as targets): one controlling client at a
    /// time. Without it every command is refused and clients only watch.
    #[arg(long)]
    pub control: bool,
    /// The ProstateBRP dialect the navigation speaks: 2021 (the current
    /// Slicer module: TARGETING aligns, MOVE_TO_TARGET inserts) or 2013 (the
    /// protocol's acceptance test: MOVE_TO_TARGET does both).
    #[arg(long, value_enum, default_value_t = Dialect::Brp2021)]
    pub brp_dialect: Dialect,
    /// How often CURRENT_POSITION goes to the navigation while the needle
    /// moves in MOVE_TO_TARGET (Hz).
    #[arg(long, default_value_t = 10.0)]
    pub position_rate: f64,
    /// Robot configuration (TOML): the stale timeout of [servo], the limits,
    /// and [zframe] robot_from_zframe.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Most clients at once; more are refused (and counted).
    #[arg(long, default_value_t = 16)]
    pub max_clients: usize,
    /// Bytes a client may have waiting to be sent before it counts as
    /// stalled and is dropped (the default is about 30 s of the stream).
    #[arg(long, default_value_t = 1 << 20, value_parser = clap::value_parser!(u64).range(4096..))]
    pub client_queue_bytes: u64,
    /// Write the port actually listened on to this file once listening (for
    /// launchers and tests that use --port 0).
    #[arg(long, value_name = "FILE")]
    pub port_file: Option<PathBuf>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every field the launcher sets survives its command line, the
    /// TLS flags and the plaintext network's alike.
    #[test]
    fn the_bridge_flags_round_trip_through_their_command_line() {
        let args = BridgeArgs {
            calibration: "/run/calibration.json".into(),
            port: 0,
            viewer_port: 0,
            viewer_port_file: Some("/run/igtl-viewer-port".into()),
            bind: IpAddr::V4(Ipv4Addr::new(10, 77, 0, 1)),
            insecure_network: false,
            tls_cert: Some("/run/server.pem".into()),
            tls_key: Some("/run/server.key".into()),
            tls_client_ca: Some("/run/ca.pem".into()),
            tls_viewers: true,
            rate: 30.0,
            every_sample: false,
            header_version: Some(1),
            control: true,
            brp_dialect: Dialect::Brp2013,
            position_rate: 5.0,
            config: Some("/run/robot.toml".into()),
            max_clients: 4,
            client_queue_bytes: 8192,
            port_file: Some("/run/igtl-port".into()),
        };
        transport::command_line::round_trip(&args).unwrap();
        transport::command_line::round_trip(&BridgeArgs {
            insecure_network: true,
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
            tls_viewers: false,
            every_sample: true,
            rate: 60.0,
            ..args
        })
        .unwrap();
    }
}
